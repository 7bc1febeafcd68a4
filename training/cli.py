"""``part-train``: the training pipeline's command line (data engine, training, evaluation, export)."""

from __future__ import annotations

from pathlib import Path

import typer

app = typer.Typer(no_args_is_help=True, help="Part-perception training pipeline: data, training, evaluation, export.")


def _parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise typer.BadParameter(f"expected i/N, got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise typer.BadParameter(f"need 0 <= i < N, got {text!r}")
    return i, n


@app.command()
def generate(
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
    classes: str | None = typer.Option(None, "--classes", help="Comma-separated subset of classes."),
    coseg: Path | None = typer.Option(None, "--coseg", help="Render COSEG shapes (DIR/shapes, DIR/gt) as frames."),
    class_name: str = typer.Option("chair", "--class", help="Class of the COSEG shapes."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Generate the synthetic RGB-D dataset (or, with --coseg, frames of real COSEG shapes)."""
    from training import data_engine
    from training.kinect import KinectNoise
    from training.segmenter import SegmenterConfig

    noise = KinectNoise(enabled=not no_noise)
    segmenter = SegmenterConfig.clean(mask_invalid_depth=True) if clean_segments else SegmenterConfig()
    if coseg is not None:
        names = data_engine.render_coseg_frames(coseg, out, class_name, scenes, seed, noise=noise, segmenter=segmenter)
        typer.echo(f"wrote {len(names)} COSEG frames to {out}")
        return
    if finalize_only:
        manifest = data_engine.finalize(out)
        typer.echo(f"manifest written: {manifest['counts']} data_hash {manifest['data_hash']}")
        return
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
    )
    manifest = data_engine.generate(out, settings, workers, frames, _parse_shard(shard), progress)
    if manifest is None:
        typer.echo("shards written; other shards missing, run the rest then `part-train generate --finalize`")
    else:
        typer.echo(f"done: {manifest['counts']} data_hash {manifest['data_hash']}")


@app.command("contact-sheet")
def contact_sheet(
    out: Path = typer.Option(..., "--out", help="PNG file to write."),
    per_class: int = typer.Option(4, "--per-class", help="Examples per class."),
    seed: int = typer.Option(0, "--seed", help="Seed of the examples."),
    classes: str | None = typer.Option(None, "--classes", help="Comma-separated subset of classes."),
) -> None:
    """A PNG grid of rendered examples per class: intensity, depth, parts, segments."""
    from training.contact_sheet import write_contact_sheet

    chosen = tuple(c.strip() for c in classes.split(",")) if classes else None
    write_contact_sheet(out, per_class=per_class, seed=seed, classes=chosen)
    typer.echo(f"wrote {out}")


def _command() -> str:
    """This process's command line as ``part-train ...`` (also when run as ``python -m training.cli``)."""
    import shlex
    import sys

    return shlex.join(["part-train", *sys.argv[1:]])


def _names(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


@app.command()
def train(
    data: Path = typer.Option(..., "--data", help="Dataset directory (shards/, manifest.json)."),
    out: Path = typer.Option(Path("runs/part-net"), "--out", help="Run directory: ckpt.pt, log.jsonl, sweep.json."),
    inputs: str = typer.Option("mask,intensity,depth,normals", "--inputs", help="Input groups, comma-separated."),
    heads: str = typer.Option(
        "full_part,object_class,reduced_part,rotation", "--heads", help="Heads; the first one feeds the others."
    ),
    rotation_mode: str = typer.Option("binned", "--rotation-mode", help="binned | regression."),
    rotation_bins: int = typer.Option(36, "--rotation-bins", help="Rotation bins (36 = 10 degrees each)."),
    optimizer: str = typer.Option("adam", "--optimizer", help="adam | sgd (momentum 0.9)."),
    lr: float = typer.Option(1e-3, "--lr", help="Learning rate."),
    batch_size: int = typer.Option(128, "--batch-size", help="Batch size per process."),
    epochs: int = typer.Option(30, "--epochs", help="Most epochs."),
    patience: int = typer.Option(5, "--patience", help="Early stopping: epochs without a better val loss."),
    seed: int = typer.Option(0, "--seed", help="Seed of weights, order and dropout."),
    threads: int = typer.Option(0, "--threads", help="Torch threads per process (0 = cores / processes)."),
    workers: int = typer.Option(0, "--workers", help="DataLoader worker processes."),
    time_limit_min: float | None = typer.Option(None, "--time-limit-min", help="Stop gracefully after this."),
    max_train_parts: int | None = typer.Option(None, "--max-train-parts", help="Train on a random subset."),
    max_val_parts: int | None = typer.Option(None, "--max-val-parts", help="Validate on a random subset."),
    conv_channels: str = typer.Option("16,32", "--conv-channels", help="Channels of the two conv modules."),
    hidden: int = typer.Option(256, "--hidden", help="Width of the shared fully connected layer."),
    dropout: float = typer.Option(0.5, "--dropout", help="Dropout before the fully connected layer."),
    jitter_shift: float = typer.Option(0.0, "--jitter-shift", help="Crop jitter: most shift, crop pixels."),
    jitter_zoom: float = typer.Option(0.0, "--jitter-zoom", help="Crop jitter: most zoom (0.1 = +-10%)."),
    rotation_sigma: float = typer.Option(
        0.0, "--rotation-sigma", help="Soft binned-rotation targets: Gaussian sigma, degrees (0 = one-hot)."
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT/ckpt.pt."),
    lr_sweep: bool = typer.Option(False, "--lr-sweep", help="Sweep lr 1e-1 ... 1e-6 instead (short runs)."),
    sweep_epochs: int = typer.Option(1, "--sweep-epochs", help="Epochs of each sweep run."),
) -> None:
    """Train the part network (single process, or under torchrun for data parallel)."""
    from training import train as trainer

    cfg = trainer.TrainConfig(
        data=str(data),
        out=str(out),
        inputs=_names(inputs),
        heads=_names(heads),
        rotation_mode=rotation_mode,
        rotation_bins=rotation_bins,
        optimizer=optimizer,
        lr=lr,
        batch_size=batch_size,
        epochs=epochs,
        patience=patience,
        seed=seed,
        threads=threads,
        workers=workers,
        time_limit_min=time_limit_min,
        max_train_parts=max_train_parts,
        max_val_parts=max_val_parts,
        conv_channels=tuple(int(c) for c in _names(conv_channels)),
        hidden=hidden,
        dropout=dropout,
        jitter_shift=jitter_shift,
        jitter_zoom=jitter_zoom,
        rotation_sigma=rotation_sigma,
        command=_command(),
    )
    if lr_sweep:
        trainer.lr_sweep(cfg, epochs=sweep_epochs)
    else:
        trainer.train(cfg, resume=resume)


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
) -> None:
    """Evaluate an ONNX model on a dataset split and/or frames: results.json, report.md, figures."""
    from training import evaluate as evaluation

    if data is None and frames is None:
        raise typer.BadParameter("give --data and/or --frames")
    if data is not None:
        r = evaluation.evaluate_split(model, data, split, out, threads=threads, symmetry=symmetry)
        keys = ("full_part", "reduced_part", "full_part_served", "reduced_part_served", "object_class_vote")
        line = f"{split}: " + ", ".join(f"{k} {r[k]['accuracy']:.3f}" for k in keys if k in r)
        if "rotation" in r:
            line += f", rotation AUC {r['rotation']['parts']['auc']:.3f}"
            if "symmetry_aware" in r["rotation"]:
                line += f" (symmetry-aware {r['rotation']['symmetry_aware']['parts']['auc']:.3f})"
        typer.echo(f"{line}, {r['samples_per_s']:.0f} parts/s -> {out / 'report.md'}")
    if frames is not None:
        f = evaluation.evaluate_frames(model, frames, out)
        acc = f["full_part"]["accuracy"]
        typer.echo(f"frames ({f['frames']}): full part {acc if acc is None else round(acc, 3)} -> {out / 'frames.md'}")


@app.command()
def export(
    checkpoint: Path = typer.Option(..., "--checkpoint", help="Training checkpoint (OUT/ckpt.pt)."),
    out: Path = typer.Option(Path("models/part-perception.onnx"), "--out", help="ONNX file to write."),
    name: str = typer.Option("part-perception", "--name", help="Model name (metadata)."),
    version: str = typer.Option(..., "--version", help="Model version (metadata)."),
    weights: str = typer.Option("best_model", "--weights", help="best_model | model (the latest epoch)."),
) -> None:
    """Export a checkpoint to the self-describing ONNX model (softmax in the graph, metadata props)."""
    from training.export import export_onnx, model_opset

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


if __name__ == "__main__":
    app()
