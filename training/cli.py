"""``part-train``: the training pipeline's command line (data engine, training, evaluation, export)."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

import typer

from training.config import TrainConfig

app = typer.Typer(no_args_is_help=True, help="Part-perception training pipeline: data, training, evaluation, export.")


def _fail(message: str, code: int = 1) -> NoReturn:
    """End the command with one line on stderr (no traceback)."""
    typer.echo(f"Error: {message}", err=True)
    raise typer.Exit(code)


def _parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise typer.BadParameter(f"expected i/N, got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise typer.BadParameter(f"need 0 <= i < N, got {text!r}")
    return i, n


#: The options each special mode of ``generate`` reads (the synthetic dataset reads all but ``--coseg`` and
#: ``--class``); any other option given on the command line is refused, not silently ignored.
_GENERATE_MODES = {
    "--finalize": {"out", "finalize_only"},
    "--coseg": {"out", "coseg", "class_name", "scenes", "seed", "clean_segments", "no_noise"},
}


def _refuse_unread_options(ctx: typer.Context, mode: str, reads: set[str]) -> None:
    """Fail with one line naming the first option given on the command line that ``mode`` does not read."""
    for param in ctx.command.params:
        source = ctx.get_parameter_source(param.name)  # typer's own click: compare by name
        if source is not None and source.name != "DEFAULT" and param.name not in reads:
            flag = "/".join(param.opts + param.secondary_opts)
            _fail(f"{flag} does not apply to {mode}", code=2)


@app.command()
def generate(
    ctx: typer.Context,
    out: Path = typer.Option(..., "--out", help="Dataset directory (shards/, manifest.json, frames/)."),
    scenes: int = typer.Option(
        25_000, "--scenes", help="Training scenes (paper: 25,000); 0 with --test-scenes: a test split only."
    ),
    test_scenes: int | None = typer.Option(None, "--test-scenes", help="Test scenes (default: scenes / 25)."),
    val_scenes: int | None = typer.Option(None, "--val-scenes", help="Validation scenes (default: 5% of train+val)."),
    seed: int = typer.Option(0, "--seed", help="Dataset seed: same seed, same bytes."),
    workers: int = typer.Option(2, "--workers", help="Worker processes."),
    frames: bool = typer.Option(False, "--frames", help="Also write every scene as a full frame under frames/."),
    shard: str = typer.Option("0/1", "--shard", help="Write only shards k with k % N == i (i/N)."),
    finalize_only: bool = typer.Option(False, "--finalize", help="Only write the manifest (all shards present)."),
    clean_segments: bool = typer.Option(False, "--clean-segments", help="One segment per part, no corruption."),
    no_noise: bool = typer.Option(False, "--no-noise", help="Keep the clean rendered depth."),
    structured_light: bool = typer.Option(
        False, "--structured-light", help="Kinect noise with the structured-light extensions fitted to real frames."
    ),
    appearance: bool = typer.Option(
        False, "--appearance", help="Randomise the intensity image: textures, labels, colour, light, camera."
    ),
    scenes_kind: str = typer.Option(
        "single", "--scenes-kind", help="single (one object alone, the paper's) | room (training.rooms)."
    ),
    room_preset: str = typer.Option(
        "default", "--room-preset", help="Room scenes: default | clutter (4-10 distractors crowded on tables)."
    ),
    classes: str | None = typer.Option(None, "--classes", help="Comma-separated subset of classes."),
    segmenter_masks: bool = typer.Option(
        False, "--segmenter-masks", help="Also add rows segmented by the service's bottom-up segmenter (shards only)."
    ),
    segmenter_params: str | None = typer.Option(
        None,
        "--segmenter-params",
        help="With --segmenter-masks: JSON of SegmenterParams fields that differ from the defaults, e.g. "
        "'{\"concavity_tolerance_deg\": 4.0}' (the trained model carries them and serves with them).",
    ),
    coseg: Path | None = typer.Option(None, "--coseg", help="Render COSEG shapes (DIR/shapes, DIR/gt) as frames."),
    class_name: str = typer.Option("chair", "--class", help="Class of the COSEG shapes."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    engine: str = typer.Option("local", "--engine", help="local (--workers processes) | ray (a Ray task a shard)."),
    address: str | None = typer.Option(None, "--address", help="--engine ray: cluster to join (default: start Ray)."),
) -> None:
    """Generate the synthetic RGB-D dataset; with --scenes 0 and --test-scenes (and/or --val-scenes) only those
    splits (an evaluation set); with --coseg, frames of real COSEG shapes; with --finalize, only the manifest.
    Options a mode does not read are refused."""
    from training import data_engine

    if coseg is not None and finalize_only:
        _fail("--coseg and --finalize are two different modes: give one", code=2)
    mode = "--coseg" if coseg is not None else "--finalize" if finalize_only else None
    if mode is not None:
        _refuse_unread_options(ctx, mode, _GENERATE_MODES[mode])
    else:
        _refuse_unread_options(
            ctx, "the synthetic dataset (without --coseg)", {p.name for p in ctx.command.params} - {"class_name"}
        )
        if scenes == 0 and not (test_scenes or val_scenes):
            _fail("--scenes 0 generates only the splits given by --test-scenes / --val-scenes: give one", code=2)
    from service.segmentation import SegmenterParams
    from training import kinect
    from training.appearance import AppearanceConfig
    from training.kinect import KinectNoise
    from training.segmenter import SegmenterConfig

    if no_noise and structured_light:
        _fail("--no-noise and --structured-light contradict each other: give one", code=2)
    noise = kinect.structured_light() if structured_light else KinectNoise(enabled=not no_noise)
    segmenter = SegmenterConfig.clean(mask_invalid_depth=True) if clean_segments else SegmenterConfig()
    if coseg is not None:
        names = data_engine.render_coseg_frames(coseg, out, class_name, scenes, seed, noise=noise, segmenter=segmenter)
        typer.echo(f"wrote {len(names)} COSEG frames to {out}")
        return
    if finalize_only:
        manifest = data_engine.finalize(out)
        typer.echo(f"manifest written: {manifest['counts']} data_hash {manifest['data_hash']}")
        return
    if scenes_kind not in data_engine.SCENES_KINDS:
        _fail(f"--scenes-kind must be one of {', '.join(data_engine.SCENES_KINDS)}, got {scenes_kind!r}", code=2)
    from training.rooms import PRESETS

    if room_preset not in PRESETS:
        _fail(f"--room-preset must be one of {', '.join(PRESETS)}, got {room_preset!r}", code=2)
    if room_preset != "default" and scenes_kind != "room":
        _fail("--room-preset is for --scenes-kind room", code=2)
    if segmenter_params is not None and not segmenter_masks:
        _fail("--segmenter-params is for --segmenter-masks", code=2)
    masks_params = None
    if segmenter_masks:
        try:
            changes = json.loads(segmenter_params) if segmenter_params else {}
            if not isinstance(changes, dict):
                raise ValueError("it must be a JSON object")
            masks_params = SegmenterParams.from_dict(changes)
        except (ValueError, TypeError) as exc:
            _fail(f"--segmenter-params: {exc}", code=2)
    counts = data_engine.default_counts(scenes)
    if test_scenes is not None:
        counts["test"] = test_scenes
    if val_scenes is not None:
        counts["val"] = val_scenes
    settings = data_engine.Settings(
        seed=seed,
        counts=counts,
        classes=tuple(c.strip() for c in classes.split(",")) if classes else data_engine.CLASSES,
        noise=noise,
        segmenter=segmenter,
        scenes_kind=scenes_kind,
        room=PRESETS[room_preset],
        segmenter_masks=masks_params,
        appearance=AppearanceConfig(enabled=appearance),
    )
    if engine == "ray":
        from training.ray_generate import generate_ray

        if shard != "0/1":
            _fail("--engine ray runs every missing shard itself: no --shard", code=2)
        manifest = generate_ray(out, settings, frames, address)
    elif engine == "local":
        manifest = data_engine.generate(out, settings, workers, frames, _parse_shard(shard), progress)
    else:
        _fail(f"--engine must be local or ray, got {engine!r}", code=2)
    if manifest is None:
        typer.echo("shards written; other shards missing, run the rest then `part-train generate --finalize`")
    else:
        typer.echo(f"done: {manifest['counts']} data_hash {manifest['data_hash']}")


@app.command("contact-sheet")
def contact_sheet(
    ctx: typer.Context,
    out: Path = typer.Option(..., "--out", help="PNG file to write."),
    scenes_kind: str = typer.Option(
        "single", "--scenes-kind", help="single (one row per class) | room (one row per room scene), as generate's."
    ),
    per_class: int = typer.Option(4, "--per-class", help="single: examples per class."),
    rows: int = typer.Option(4, "--rows", help="room: room scenes (training scenes 0, 20, 40, ... of the seed)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the examples (room: the dataset seed of generate)."),
    classes: str | None = typer.Option(None, "--classes", help="Comma-separated subset of classes."),
) -> None:
    """A PNG grid of rendered examples: per class (intensity, depth, parts, segments) or, with --scenes-kind
    room, per room scene (the whole frame: intensity, depth, instances by class, parts, segments)."""
    from training.contact_sheet import write_contact_sheet
    from training.data_engine import SCENES_KINDS

    if scenes_kind not in SCENES_KINDS:
        _fail(f"--scenes-kind must be one of {', '.join(SCENES_KINDS)}, got {scenes_kind!r}", code=2)
    unread = "rows" if scenes_kind == "single" else "per_class"
    _refuse_unread_options(ctx, f"--scenes-kind {scenes_kind}", {p.name for p in ctx.command.params} - {unread})
    chosen = tuple(c.strip() for c in classes.split(",")) if classes else None
    try:
        write_contact_sheet(out, per_class=per_class, seed=seed, classes=chosen, scenes_kind=scenes_kind, rows=rows)
    except ValueError as error:
        _fail(str(error), code=2)
    typer.echo(f"wrote {out}")


def _command() -> str:
    """This process's command line as ``part-train ...`` (also when run as ``python -m training.cli``)."""
    import shlex
    import sys

    return shlex.join(["part-train", *sys.argv[1:]])


def _names(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def _cli_type(kind: Any) -> Any:
    """The option type of a config field's type: tuples are given comma-separated (a ``str`` option)."""
    return str if typing.get_origin(kind) is tuple else kind


def _cli_default(value: Any) -> Any:
    return ",".join(str(v) for v in value) if isinstance(value, tuple) else value


def _from_cli(value: Any, kind: Any) -> Any:
    """A config field's value from its option's value (``"16,32"`` -> ``(16, 32)`` for a tuple of ints)."""
    if typing.get_origin(kind) is not tuple:
        return value
    element = typing.get_args(kind)[0]
    return tuple(element(v) for v in _names(value))


def config_options(config: type, skip: tuple[str, ...] = ()) -> Callable[[Callable], Callable]:
    """Give a command one option per field of the dataclass ``config`` (``--field-name``; the field's default
    and its ``help`` metadata), so the defaults live in the dataclass only. The command receives the fields'
    values as ``config_values`` (a dict ready for ``config(**config_values)``); fields in ``skip`` are left out.
    """
    kinds = typing.get_type_hints(config)
    fields = [f for f in dataclasses.fields(config) if f.name not in skip]

    def decorate(command: Callable) -> Callable:
        own = [p for p in inspect.signature(command, eval_str=True).parameters.values() if p.name != "config_values"]
        added = []
        for f in fields:
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            default = ... if required else _cli_default(f.default)
            option = typer.Option(default, "--" + f.name.replace("_", "-"), help=f.metadata.get("help"))
            added.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=option,
                                           annotation=_cli_type(kinds[f.name])))  # fmt: skip

        @functools.wraps(command)
        def run(**kwargs: Any) -> Any:
            values = {f.name: _from_cli(kwargs.pop(f.name), kinds[f.name]) for f in fields}
            return command(config_values=values, **kwargs)

        params = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own] + added
        run.__signature__ = inspect.Signature(params)
        run.__annotations__ = {p.name: p.annotation for p in params}
        return run

    return decorate


def _require_split(data: Path, split: str) -> None:
    """Fail with one line when ``data`` has no shards of ``split``."""
    if not any((data / "shards").glob(f"{split}-*.npz")):
        _fail(f"no {split} data in {data}/shards: run `part-train generate --out {data}` first")


@app.command()
@config_options(TrainConfig, skip=("command",))
def train(
    config_values: dict,
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/ckpt.pt."),
    lr_sweep: bool = typer.Option(False, "--lr-sweep", help="Sweep lr 1e-1 ... 1e-6 instead (short runs)."),
    sweep_epochs: int = typer.Option(1, "--sweep-epochs", help="Epochs of each sweep run."),
) -> None:
    """Train the part network (single process, or under torchrun for data parallel)."""
    from training import train as trainer

    try:
        cfg = TrainConfig(**config_values, command=_command())
        cfg.net_config()
    except ValueError as exc:
        _fail(str(exc))
    for data_dir in cfg.data_dirs:
        for split in ("train", "val"):
            _require_split(Path(data_dir), split)
    if cfg.init_from and not Path(cfg.init_from).is_file():
        _fail(f"--init-from: model not found: {cfg.init_from}")
    if resume and not (Path(cfg.out) / trainer.CHECKPOINT).is_file():
        _fail(f"--resume: no checkpoint {Path(cfg.out) / trainer.CHECKPOINT} to continue")
    if lr_sweep:
        trainer.lr_sweep(cfg, epochs=sweep_epochs)
    else:
        trainer.train(cfg, resume=resume)


@app.command()
def curves(
    run: Path = typer.Option(..., "--run", help="Training run folder (ckpt.pt or log.jsonl)."),
    out: Path | None = typer.Option(None, "--out", help="PNG to write (default RUN/curves.png)."),
) -> None:
    """Redraw a run's training curves (loss and accuracy per epoch, train and validation) from its history."""
    from training.curves import CURVES, plot_training_curves, run_history

    try:
        history = run_history(run)
    except FileNotFoundError as exc:
        _fail(str(exc))
    path = plot_training_curves(history, out or run / CURVES, title=run.name)
    typer.echo(f"wrote {path} ({len(history)} epochs)")


@app.command()
def evaluate(
    model: Path = typer.Option(..., "--model", help="ONNX model file."),
    data: Path | None = typer.Option(None, "--data", help="Dataset directory to evaluate a split of."),
    split: str = typer.Option("test", "--split", help="train | val | test."),
    frames: Path | None = typer.Option(None, "--frames", help="Folder of frames with NAME.truth.json."),
    out: Path = typer.Option(Path("runs/eval"), "--out", help="Report directory."),
    threads: int = typer.Option(0, "--threads", help="onnxruntime threads (0 = default)."),
    symmetry: bool = typer.Option(
        True, "--symmetry/--no-symmetry", help="Also score rotation symmetry-aware (orders cached in DATA)."
    ),
    mask_source: str = typer.Option(
        "truth",
        "--mask-source",
        help="Rows of --data made with --segmenter-masks: truth (corrupted-truth masks, the usual protocol) | "
        "segmenter (the service's own segmentation) | all.",
    ),
    segmentation: str = typer.Option(
        "given",
        "--segmentation",
        help="given: the frames' own masks | auto: --frames sent without masks, the service segments them "
        "(needs per-pixel truth: room frames, or --clean-segments frames); writes OUT/mask_free.md.",
    ),
) -> None:
    """Evaluate an ONNX model on a dataset split and/or frames: results.json, report.md, figures."""
    from training import evaluate as evaluation

    if data is None and frames is None:
        raise typer.BadParameter("give --data and/or --frames")
    if not model.is_file():
        _fail(f"model not found: {model} (write one with `part-train export`)")
    if data is not None:
        _require_split(data, split)
    if frames is not None and not frames.is_dir():
        _fail(f"not a folder of frames: {frames}")
    if data is not None:
        r = evaluation.evaluate_split(
            model, data, split, out, threads=threads, symmetry=symmetry, mask_source=mask_source
        )
        keys = (
            "full_part",
            "reduced_part",
            "full_part_served",
            "reduced_part_served",
            "full_part_answered",
            "object_class_vote",
        )
        line = f"{split}: " + ", ".join(f"{k} {r[k]['accuracy']:.3f}" for k in keys if k in r)
        if "rotation" in r:
            line += f", rotation AUC {r['rotation']['parts']['auc']:.3f}"
            if "symmetry_aware" in r["rotation"]:
                line += f" (symmetry-aware {r['rotation']['symmetry_aware']['parts']['auc']:.3f})"
        if "room" in r:
            room = r["room"]
            line += ", room: " + ", ".join(
                f"{k} {room[k]:.3f}"
                for k in ("vote_known", "unknown_answered_unknown", "full_part_known", "full_part_known_answered")
                if room.get(k) is not None
            )
        typer.echo(f"{line}, {r['samples_per_s']:.0f} parts/s -> {out / 'report.md'}")
    if segmentation not in ("given", "auto"):
        raise typer.BadParameter("must be given or auto", param_hint="--segmentation")
    if frames is not None and segmentation == "auto":
        from training.segmentation_eval import evaluate_mask_free, format_summary

        summary = evaluate_mask_free(model, frames)
        out.mkdir(parents=True, exist_ok=True)
        (out / "mask_free.json").write_text(json.dumps(summary, indent=2) + "\n")
        (out / "mask_free.md").write_text(format_summary(str(frames), summary) + "\n")
        typer.echo(format_summary(str(frames), summary))
    elif frames is not None:
        f = evaluation.evaluate_frames(model, frames, out)
        acc = f["full_part"]["accuracy"]
        typer.echo(f"frames ({f['frames']}): full part {acc if acc is None else round(acc, 3)} -> {out / 'frames.md'}")


@app.command("evaluate-real")
def evaluate_real(
    model: Path = typer.Option(..., "--model", help="ONNX model file."),
    mosd: Path = typer.Option(Path("../shared/data/real"), "--mosd", help="Folder of mOSD frames (NAME.objects.png)."),
    chairs: Path = typer.Option(Path("tests/data/real"), "--chairs", help="Folder of hand-labelled chair frames."),
    out: Path = typer.Option(Path("runs/eval-real"), "--out", help="Report directory (real.md, real.json)."),
) -> None:
    """Evaluate an ONNX model on real sensor frames: mOSD objects (unknown? found mask-free?) and real chairs."""
    from training.real_eval import evaluate_real as run
    from training.real_eval import format_real

    if not model.is_file():
        _fail(f"model not found: {model} (write one with `part-train export`)")
    for folder in (mosd, chairs):
        if not folder.is_dir():
            _fail(f"not a folder of frames: {folder}")
    report = run(model, mosd, chairs)
    out.mkdir(parents=True, exist_ok=True)
    (out / "real.json").write_text(json.dumps(report, indent=2) + "\n")
    text = format_real(report, model.name)
    (out / "real.md").write_text(text + "\n")
    typer.echo(text)


@app.command("fit-merge")
def fit_merge(
    frames: list[Path] = typer.Option(..., "--frames", help="Frame folders with NAME.instances.png (a val split)."),
    out: Path = typer.Option(
        Path("service/segmentation/merge_trees.json"), "--out", help="Where the fitted trees go (JSON)."
    ),
    model: Path | None = typer.Option(None, "--model", help="Take the segmenter's parameters from this model."),
    trees: int = typer.Option(150, "--trees", help="Boosted trees."),
    depth: int = typer.Option(4, "--depth", help="Depth of each tree."),
    min_leaf: int = typer.Option(20, "--min-leaf", help="Fewest pairs in a leaf."),
    seed: int = typer.Option(0, "--seed", help="Random seed of the fit."),
) -> None:
    """Fit the segmenter's learned merge of neighbouring objects (service.segmentation.merge) on frames with
    per-pixel object truth, e.g. `part-train generate --scenes-kind room --scenes 0 --val-scenes N --frames`."""
    _fit_segmenter_trees("merge", frames, out, model, trees, depth, min_leaf, seed)


@app.command("fit-objectness")
def fit_objectness(
    frames: list[Path] = typer.Option(..., "--frames", help="Frame folders with NAME.instances.png (a val split)."),
    out: Path = typer.Option(
        Path("service/segmentation/objectness_trees.json"), "--out", help="Where the fitted trees go (JSON)."
    ),
    model: Path | None = typer.Option(None, "--model", help="Take the segmenter's parameters from this model."),
    trees: int = typer.Option(150, "--trees", help="Boosted trees."),
    depth: int = typer.Option(4, "--depth", help="Depth of each tree."),
    min_leaf: int = typer.Option(20, "--min-leaf", help="Fewest objects in a leaf."),
    seed: int = typer.Option(0, "--seed", help="Random seed of the fit."),
) -> None:
    """Fit the segmenter's learned objectness (service.segmentation.objectness: which objects after the merge are
    whole objects) on frames with per-pixel object truth, e.g. `part-train generate --scenes-kind room --scenes 0
    --val-scenes N --frames`."""
    _fit_segmenter_trees("objectness", frames, out, model, trees, depth, min_leaf, seed)


def _fit_segmenter_trees(
    kind: str, frames: list[Path], out: Path, model: Path | None, trees: int, depth: int, min_leaf: int, seed: int
) -> None:
    from service.segmentation import SegmenterParams
    from training.merge_fit import collect, fit_trees

    for folder in frames:
        if not folder.is_dir():
            _fail(f"not a folder of frames: {folder}")
    params = SegmenterParams()
    if model is not None:
        from service.model import ModelError, PartModel

        try:
            params = SegmenterParams.from_dict(PartModel(model).metadata.segmenter)
        except (ModelError, ValueError) as exc:
            _fail(f"cannot read the segmenter's parameters from {model}: {exc}")
    x, y = collect(frames, params, kind)
    rows = "pairs" if kind == "merge" else "objects"
    if len(y) == 0:
        _fail(f"the frames gave no {rows} (do they have NAME.instances.png?)")
    try:
        fitted = fit_trees(x, y, trees=trees, depth=depth, min_leaf=min_leaf, seed=seed, kind=kind)
    except ValueError as exc:
        _fail(str(exc))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(fitted.to_dict(), separators=(",", ":")) + "\n")
    positive = "of one object" if kind == "merge" else "whole objects"
    typer.echo(f"fitted {trees} trees on {len(y)} {rows} ({int(y.sum())} {positive}); wrote {out}")


@app.command()
def export(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="Training checkpoint (OUT/ckpt.pt)."),
    out: Path | None = typer.Option(
        None, "--out", help="ONNX file to write (default: NAME.onnx beside the checkpoint, in the run's folder)."
    ),
    name: str = typer.Option("part-perception", "--name", help="Model name (metadata)."),
    version: str = typer.Option(..., "--version", help="Model version (metadata)."),
    weights: str = typer.Option("best_model", "--weights", help="best_model | model (the latest epoch)."),
) -> None:
    """Export a checkpoint to the self-describing ONNX model (softmax in the graph, metadata props)."""
    from training.export import export_onnx, model_opset

    if not checkpoint.is_file():
        _fail(f"checkpoint not found: {checkpoint} (train one with `part-train train`)")
    out = out or checkpoint.parent / f"{name}.onnx"
    meta = export_onnx(checkpoint, out, name, version, export_command=_command(), weights=weights)
    typer.echo(f"wrote {out}: {meta.name} {meta.version}, heads {meta.heads}, opset {model_opset(out)}")


@app.command("experiments-report")
def experiments_report(
    runs: Path = typer.Option(Path("runs"), "--runs", help="Folder holding the exp-* run directories."),
    best: Path = typer.Option(..., "--best", help="results.json of the shipped model's test evaluation."),
    best_clean: Path | None = typer.Option(None, "--best-clean", help="Its results.json on clean segments."),
    out: Path = typer.Option(..., "--out", help="Markdown file to write."),
) -> None:
    """The paper's experiments table: our figures beside the paper's."""
    from training.experiments import experiments_report as report

    out.write_text(report(runs, best, best_clean))
    typer.echo(f"wrote {out}")


@app.command()
def realism(
    real: Path = typer.Option(..., "--real", help="Folder of real frames (plain layout; mOSD NAME.objects.png used)."),
    synthetic: Path = typer.Option(..., "--synthetic", help="Folder of generated frames (`generate --frames`)."),
    out: Path = typer.Option(Path("runs/realism"), "--out", help="Folder for realism.md, realism.json, realism.png."),
    exclude: str = typer.Option(
        "redwood", "--exclude", help="Comma-separated name prefixes of real frames to leave out (redwood: rendered)."
    ),
    max_frames: int | None = typer.Option(None, "--max-frames", help="Use at most this many synthetic frames."),
) -> None:
    """Sim-to-real gap: the same depth and intensity statistics on real and generated frames, side by side."""
    from training.realism import realism_report

    for folder in (real, synthetic):
        if not folder.is_dir():
            raise typer.BadParameter(f"not a folder: {folder}")
    rows = realism_report(real, synthetic, out, _names(exclude), max_frames)
    met = sum(1 for r in rows if r["within"])
    typer.echo(f"{met}/{sum(1 for r in rows if r['within'] is not None)} figures within 20% -> {out / 'realism.md'}")


if __name__ == "__main__":
    app()
