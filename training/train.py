"""Train the part network: one loop, readable in one go.

Single process: ``part-train train --data DIR --out runs/x``. Data parallel on CPU (gloo) or across
machines: ``torchrun --nproc_per_node 2 -m training.cli train --data DIR --out runs/x``; every rank
trains on its DistributedSampler share, gradients are averaged, and only rank 0 writes.

Loss = sum over the selected heads of their cross-entropies; a regression rotation head adds the mean
symmetric angular error in units of 180 degrees (so it lies in [0, 1] like a probability loss).
Optional augmentation (``training.augment``): crop jitter of the training inputs (``jitter_shift`` crop
pixels, ``jitter_zoom``, ``jitter_aspect``), mirror images (``mirror``) and soft binned-rotation targets
(``rotation_sigma`` degrees); off by default.
Every epoch ``OUT/ckpt.pt`` is rewritten with the latest state (for ``--resume``) and the weights of
the best validation epoch (what ``part-train export`` ships).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel
from torch.optim.lr_scheduler import ReduceLROnPlateau
from torch.utils.data import BatchSampler, DataLoader, DistributedSampler, SequentialSampler, Subset
from tqdm import tqdm

from service.crops import expand_channels
from training.augment import soft_rotation_targets
from training.config import TrainConfig
from training.curves import CURVES, plot_training_curves
from training.net import NetConfig, PartNet, angular_error
from training.part_dataset import PartsDataset, data_hashes, load_parts, segmenter_settings
from training.warm_start import read_onnx_weights, warm_start

#: The checkpoint file in a run folder.
CHECKPOINT = "ckpt.pt"
#: Learning rates of ``--lr-sweep`` (the paper's sweep, 1e-1 ... 1e-6).
SWEEP_LRS: tuple[float, ...] = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)


def head_losses(
    logits: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], cfg: NetConfig, rotation_sigma: float = 0.0
) -> dict:
    """Per-head mean losses (scalars) of a batch; ``rotation_sigma`` > 0 (degrees): binned rotation
    against :func:`training.augment.soft_rotation_targets` instead of the one-hot bin. The rotation loss is
    the mean over the parts with ``rotation_weight`` 1 (objects of the 8 classes; unknown objects' are 0)."""
    losses = {}
    for head, out in logits.items():
        if head == "rotation":
            if cfg.rotation_mode == "regression":
                per_part = angular_error(out[:, 0], targets["rotation"]) / 180.0
            elif rotation_sigma > 0:
                soft = soft_rotation_targets(targets["rotation"], cfg.rotation_bins, rotation_sigma)
                per_part = F.cross_entropy(out, soft, reduction="none")
            else:
                per_part = F.cross_entropy(out, targets["rotation_bin"], reduction="none")
            weight = targets["rotation_weight"]
            losses[head] = (per_part * weight).sum() / weight.sum().clamp(min=1.0)
        else:
            losses[head] = F.cross_entropy(out, targets[head])
    return losses


def head_scores(logits: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], cfg: NetConfig) -> dict:
    """Per-head sums over a batch: correct predictions (classification) or angular error in degrees (rotation)."""
    scores = {}
    for head, out in logits.items():
        if head == "rotation":
            if cfg.rotation_mode == "regression":
                predicted = out[:, 0]
            else:
                predicted = (out.argmax(1).float() + 0.5) * cfg.rotation_bin_width
            scores["rotation_error"] = angular_error(predicted, targets["rotation"]).sum().item()
        else:
            scores[head] = (out.argmax(1) == targets[head]).sum().item()
    return scores


def _world() -> tuple[int, int, int]:
    """(rank, world size, local world size); initialises the gloo process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
    rank = dist.get_rank() if world > 1 else 0
    return rank, world, int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))


def _all_sum(values: list[float], world: int) -> list[float]:
    if world == 1:
        return values
    t = torch.tensor(values, dtype=torch.float64)
    dist.all_reduce(t)
    return t.tolist()


def _subset(ds: PartsDataset, limit: int | None, seed: int) -> PartsDataset | Subset:
    if limit is None or limit >= len(ds):
        return ds
    return Subset(ds, np.sort(np.random.default_rng(seed).choice(len(ds), limit, replace=False)).tolist())


def _batches(ds, sampler, batch_size: int, workers: int) -> DataLoader:
    """Batches fetched whole: the dataset gets each batch's index list (one vectorised fetch, no collation)."""
    return DataLoader(
        ds, sampler=BatchSampler(sampler, batch_size, drop_last=False), batch_size=None, num_workers=workers
    )


@torch.no_grad()
def validate(net: PartNet, ds, cfg: TrainConfig, rank: int, world: int) -> dict[str, float]:
    """Validation loss and metrics over ``ds``, each rank taking every ``world``-th sample."""
    net.eval()
    share = Subset(ds, list(range(rank, len(ds), world)))
    loader = _batches(share, SequentialSampler(share), 4 * cfg.batch_size, cfg.workers)
    sums: dict[str, float] = {}
    for x, y in loader:
        logits = net(x)
        losses = head_losses(logits, y, net.config, cfg.rotation_sigma)
        stats = {"loss": sum(losses.values()).item() * len(x)}
        stats |= {f"loss_{k}": v.item() * len(x) for k, v in losses.items()}
        stats |= head_scores(logits, y, net.config)
        for k, v in stats.items():
            sums[k] = sums.get(k, 0.0) + v
    keys = sorted(sums)
    totals = _all_sum([float(len(share))] + [sums[k] for k in keys], world)
    n = max(totals[0], 1.0)
    return {k: v / n for k, v in zip(keys, totals[1:], strict=True)}


def read_checkpoint(path: str | Path) -> dict:
    """A ``ckpt.pt``'s state, loaded with ``weights_only=True``: it holds only tensors and JSON-able values."""
    return torch.load(path, weights_only=True, map_location="cpu")


def _save(path: Path, state: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def weights_sha256(net: torch.nn.Module) -> str:
    """SHA-256 of the network's parameters and buffers (compare ranks or runs bit for bit)."""
    digest = hashlib.sha256()
    for name, tensor in net.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def _fmt_time(seconds: float) -> str:
    return f"{int(seconds // 60)}m{int(seconds % 60):02d}s"


def _copy_weights(net: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in net.state_dict().items()}


@dataclass
class Data:
    """A run's parts: the train split (``train_ds``, whose epoch drives the jitter), the subsets trained and
    validated on, the train loader and its sampler, the input channels and their normalisation statistics."""

    channels: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray
    train_ds: PartsDataset
    train_set: PartsDataset | Subset
    val_set: PartsDataset | Subset
    sampler: DistributedSampler
    loader: DataLoader


def load_data(cfg: TrainConfig, rank: int, world: int, statistics: tuple | None = None) -> Data:
    """The train and val parts of ``cfg.data_dirs`` (objects under ``cfg.min_visible_fraction`` left out),
    normalised with ``statistics`` ((mean, scale), e.g. a resumed run's or a warm start's) or with statistics
    of ``cfg.stat_samples`` training samples of all the folders."""
    channels = expand_channels(cfg.inputs)
    segmenter_settings(cfg.data_dirs)  # folders whose segmenter rows disagree fail here, not at the first checkpoint
    train_ds = PartsDataset(
        load_parts(cfg.data_dirs, "train", cfg.min_visible_fraction),
        channels,
        rotation_bins=cfg.rotation_bins,
        jitter=(cfg.jitter_shift, cfg.jitter_zoom, cfg.jitter_aspect),
        seed=cfg.seed,
        mirror=cfg.mirror,
    )
    if statistics is not None:
        mean, scale = (np.asarray(v, np.float32) for v in statistics)
    else:
        mean, scale = train_ds.statistics(cfg.stat_samples, cfg.seed)
    train_ds.mean, train_ds.scale = mean, scale
    val_parts = load_parts(cfg.data_dirs, "val", cfg.min_visible_fraction)
    val_ds = PartsDataset(val_parts, channels, mean, scale, cfg.rotation_bins)
    train_set = _subset(train_ds, cfg.max_train_parts, cfg.seed)
    val_set = _subset(val_ds, cfg.max_val_parts, cfg.seed)
    if len(train_set) == 0 or len(val_set) == 0:
        raise ValueError(f"{cfg.data}: the train and val splits need at least one part each")
    sampler = DistributedSampler(train_set, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed)
    loader = _batches(train_set, sampler, cfg.batch_size, cfg.workers)
    return Data(channels, mean, scale, train_ds, train_set, val_set, sampler, loader)


def run_net_config(cfg: TrainConfig, data: Data) -> NetConfig:
    """The run's net: heads of the open taxonomy when the data has unknown objects (``taxonomy`` auto)."""
    has_unknown = data.train_ds.has_unknown
    net_cfg = cfg.net_config(knows_unknown=has_unknown)
    if has_unknown and not net_cfg.knows_unknown:
        raise ValueError(f"{cfg.data_dirs}: the data has unknown objects, which taxonomy 'closed' cannot learn")
    return net_cfg


def _optimiser(cfg: TrainConfig, net: PartNet) -> tuple[torch.optim.Optimizer, ReduceLROnPlateau]:
    if cfg.optimizer == "adam":
        optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    else:
        optimizer = torch.optim.SGD(net.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    return optimizer, ReduceLROnPlateau(optimizer, factor=cfg.plateau_factor, patience=cfg.plateau_patience)


@dataclass
class Progress:
    """Where a run stands after its last finished epoch; ``history`` holds one record per epoch."""

    epoch: int = 0
    best_val: float = math.inf
    bad_epochs: int = 0
    history: list[dict] = field(default_factory=list)
    stopped: str | None = None


def train_epoch(
    model: torch.nn.Module,
    data: Data,
    optimizer: torch.optim.Optimizer,
    cfg: TrainConfig,
    epoch: int,
    rank: int,
    world: int,
    deadline: float = math.inf,
) -> tuple[dict[str, float], int, float, bool]:
    """One pass over this rank's share of the training parts: (per-key sums over the samples, samples seen,
    samples/s over all ranks, whether rank 0's clock passing ``deadline`` (``time.monotonic()`` seconds)
    stopped it early)."""
    net_cfg = cfg.net_config()
    data.sampler.set_epoch(epoch)
    data.train_ds.set_epoch(epoch)
    torch.manual_seed(cfg.seed + 1000 * epoch + rank)  # dropout masks: reproducible per epoch and rank
    model.train()
    t_epoch, seen, sums, speed = time.monotonic(), 0, {}, 0.0
    bar = tqdm(
        data.loader,
        desc=f"epoch {epoch + 1}/{cfg.epochs}",
        disable=rank != 0,
        mininterval=1.0 if sys.stderr.isatty() else 30.0,
        dynamic_ncols=True,
    )
    with bar:
        for x, y in bar:
            logits = model(x)
            losses = head_losses(logits, y, net_cfg, cfg.rotation_sigma)
            loss = sum(losses.values())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

            seen += len(x)
            batch = {"loss": loss.item() * len(x)} | head_scores(logits, y, net_cfg)
            for k, v in batch.items():
                sums[k] = sums.get(k, 0.0) + v
            speed = seen * world / (time.monotonic() - t_epoch)
            postfix = {"loss": f"{sums['loss'] / seen:.3f}", "samples/s": f"{speed:.0f}"}
            postfix |= {f"acc_{h}": f"{sums[h] / seen:.3f}" for h in cfg.heads if h in sums}
            bar.set_postfix(postfix, refresh=False)

            stop = torch.tensor([time.monotonic() > deadline])
            if world > 1:
                dist.broadcast(stop, 0)
            if stop.item():
                return sums, seen, speed, True
    return sums, seen, speed, False


def checkpoint_state(
    cfg: TrainConfig,
    net: PartNet,
    best_model: dict[str, torch.Tensor],
    optimizer: torch.optim.Optimizer,
    scheduler: ReduceLROnPlateau,
    progress: Progress,
    data: Data,
) -> dict:
    """What ``ckpt.pt`` keeps: tensors (weights, optimiser state) and JSON-able values only."""
    return {
        "model": net.state_dict(),
        "best_model": best_model,
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "epoch": progress.epoch,
        "best_val": progress.best_val,
        "bad_epochs": progress.bad_epochs,
        "history": progress.history,
        "stopped": progress.stopped,
        "config": asdict(cfg),
        "net_config": net.config.to_dict(),
        "channels": list(data.channels),
        "mean": np.asarray(data.mean).tolist(),
        "scale": np.asarray(data.scale).tolist(),
        "data_hash": data_hashes(cfg.data_dirs),
        "segmenter": segmenter_settings(cfg.data_dirs),
    }


def _restore(state: dict, net: PartNet, optimizer, scheduler) -> tuple[Progress, dict[str, torch.Tensor]]:
    net.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    progress = Progress(state["epoch"], state["best_val"], state["bad_epochs"], list(state["history"]))
    return progress, state["best_model"]


def _epoch_line(record: dict, val: dict, progress: Progress, cfg: TrainConfig, eta_s: float) -> str:
    accs = " ".join(f"{h} {val[h]:.3f}" for h in cfg.heads if h in val)
    rot = f" rot_err {val['rotation_error']:.1f}deg" if "rotation_error" in val else ""
    return (
        f"epoch {progress.epoch}: train loss {record['train_loss']:.4f} val loss {val['loss']:.4f} "
        f"acc {accs}{rot} | {record['samples_per_s']:.0f} samples/s, lr {record['lr']:.1e}, "
        f"elapsed {_fmt_time(record['elapsed_s'])}, ETA {_fmt_time(eta_s)}"
        + (f" | best {progress.best_val:.4f}" if progress.bad_epochs else " | new best")
    )


def train(cfg: TrainConfig, resume: bool = False) -> dict:
    """Train, checkpoint every epoch into ``cfg.out``; return a summary (best val loss, epochs, speed).

    Rank 0 writes ``OUT/ckpt.pt`` (:func:`checkpoint_state`), appends the epoch's record to ``OUT/log.jsonl``
    and redraws ``OUT/curves.png`` (:func:`training.curves.plot_training_curves`).
    """
    t_start = time.monotonic()
    rank, world, local_world = _world()
    torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // local_world))
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    ckpt_path = out / CHECKPOINT
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    say = print if rank == 0 else (lambda *a, **k: None)

    # --- data, model, optimiser, schedule (or where a stopped run left them) -----------------------
    state = read_checkpoint(ckpt_path) if resume else None
    source = read_onnx_weights(cfg.init_from) if cfg.init_from and state is None else None
    stats = (
        (state["mean"], state["scale"]) if state else (source.metadata.mean, source.metadata.scale) if source else None
    )
    data = load_data(cfg, rank, world, stats)
    net = PartNet(run_net_config(cfg, data))
    if source is not None:
        if list(source.metadata.channels) != list(data.channels):
            raise ValueError(f"{cfg.init_from}: input channels {source.metadata.channels}, not {list(data.channels)}")
        grown = warm_start(net, source, cfg.seed)
        say(f"warm start from {source.path} ({source.metadata.version}); grown: {', '.join(grown) or 'none'}")
    model = DistributedDataParallel(net) if world > 1 else net
    optimizer, scheduler = _optimiser(cfg, net)
    progress, best_model = Progress(), _copy_weights(net)
    if state is not None:
        progress, best_model = _restore(state, net, optimizer, scheduler)
        say(f"resumed {ckpt_path} after epoch {progress.epoch}, best val loss {progress.best_val:.4f}")
    say(
        f"train {len(data.train_set)} parts, val {len(data.val_set)} parts, channels {list(data.channels)}, heads "
        f"{list(cfg.heads)}, {world} process(es) x {torch.get_num_threads()} thread(s)"
    )

    # --- the loop: train an epoch, validate, keep the best weights, checkpoint -----------------------
    limit_s = cfg.time_limit_min * 60 if cfg.time_limit_min else math.inf
    val_s, speed = 0.0, 0.0
    while progress.epoch < cfg.epochs and progress.stopped is None:
        t_epoch = time.monotonic()
        sums, seen, speed, timed_out = train_epoch(
            model, data, optimizer, cfg, progress.epoch, rank, world,
            deadline=t_start + limit_s - val_s,  # the last validation's time kept in hand
        )  # fmt: skip
        progress.epoch += 1

        t_val = time.monotonic()
        val = validate(net, data.val_set, cfg, rank, world)
        val_s = time.monotonic() - t_val
        scheduler.step(val["loss"])
        if math.isfinite(val["loss"]) and val["loss"] < progress.best_val:
            progress.best_val, progress.bad_epochs = val["loss"], 0
            best_model = _copy_weights(net)
        else:
            progress.bad_epochs += 1
        if progress.bad_epochs >= cfg.patience:
            progress.stopped = "early_stopping"
        elif progress.epoch >= cfg.epochs or timed_out:
            progress.stopped = "time_limit" if timed_out else "epochs"

        record = {"epoch": progress.epoch, "lr": optimizer.param_groups[0]["lr"], "samples_per_s": speed}
        record |= {f"train_{k}": v / max(seen, 1) for k, v in sums.items()} | {f"val_{k}": v for k, v in val.items()}
        record |= {"epoch_s": time.monotonic() - t_epoch, "val_s": val_s}
        progress.history.append(record)
        elapsed = time.monotonic() - t_start
        eta_s = 0.0 if progress.stopped else min((cfg.epochs - progress.epoch) * record["epoch_s"], limit_s - elapsed)
        say(_epoch_line(record | {"elapsed_s": elapsed}, val, progress, cfg, eta_s))
        if rank == 0:
            _save(ckpt_path, checkpoint_state(cfg, net, best_model, optimizer, scheduler, progress, data))
            with open(out / "log.jsonl", "a") as log:
                log.write(json.dumps(record) + "\n")
            plot_training_curves(progress.history, out / CURVES, title=f"{out.name}: {cfg.data}")
    if world > 1:
        dist.barrier()
    summary = {
        "rank": rank,
        "world_size": world,
        "checkpoint": str(ckpt_path),
        "best_val_loss": progress.best_val,
        "epochs": progress.epoch,
        "stopped": progress.stopped,
        "train_samples_per_s": speed,
        "minutes": (time.monotonic() - t_start) / 60,
        "weights_sha256": weights_sha256(net),
    }
    # One write of the whole line: with unbuffered stdout print() writes text and newline separately, and
    # the ranks' lines, sharing one pipe, could interleave.
    sys.stdout.write(f"rank {rank} done: {json.dumps(summary)}\n")
    sys.stdout.flush()
    return summary


def lr_sweep(cfg: TrainConfig, lrs: tuple[float, ...] = SWEEP_LRS, epochs: int = 1) -> dict:
    """Short runs (``epochs`` each, into ``OUT/sweep/lr-<lr>``) per learning rate; pick the best val loss.

    ``cfg.time_limit_min`` is the budget of the whole sweep, split evenly between the runs.
    Writes ``OUT/sweep.json`` ({"runs": [{"lr", "best_val_loss", ...}], "best_lr"}).
    """
    per_run = cfg.time_limit_min / len(lrs) if cfg.time_limit_min else None
    runs = []
    for lr in lrs:
        out = str(Path(cfg.out) / "sweep" / f"lr-{lr:.0e}")
        run_cfg = replace(cfg, lr=lr, epochs=epochs, out=out, time_limit_min=per_run)
        runs.append({"lr": lr} | train(run_cfg))
    finite = [r for r in runs if math.isfinite(r["best_val_loss"])]
    if not finite:
        raise RuntimeError("no learning rate of the sweep reached a finite validation loss")
    result = {"runs": runs, "best_lr": min(finite, key=lambda r: r["best_val_loss"])["lr"]}
    rank = dist.get_rank() if dist.is_initialized() else 0
    if rank == 0:
        Path(cfg.out).mkdir(parents=True, exist_ok=True)
        (Path(cfg.out) / "sweep.json").write_text(json.dumps(result, indent=2))
        for r in runs:
            print(f"lr {r['lr']:.0e}: best val loss {r['best_val_loss']:.4f}")
        print(f"best learning rate: {result['best_lr']:.0e}")
    return result
