"""Train the part network: one loop, readable in one go.

Single process: ``part-train train --data DIR --out runs/x``. Data parallel on CPU (gloo) or across
machines: ``torchrun --nproc_per_node 2 -m training.cli train --data DIR --out runs/x``; every rank
trains on its DistributedSampler share, gradients are averaged, and only rank 0 writes.

Loss = sum over the selected heads of their cross-entropies; a regression rotation head adds the mean
symmetric angular error in units of 180 degrees (so it lies in [0, 1] like a probability loss).
Optional augmentation (``training.augment``): crop jitter of the training inputs (``jitter_shift`` crop
pixels, ``jitter_zoom``) and soft binned-rotation targets (``rotation_sigma`` degrees); off by default.
Every epoch ``OUT/ckpt.pt`` is rewritten with the latest state (for ``--resume``) and the weights of
the best validation epoch (what ``part-train export`` ships).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import BatchSampler, DataLoader, DistributedSampler, SequentialSampler, Subset
from tqdm import tqdm

from service.crops import expand_channels
from training.augment import soft_rotation_targets
from training.data_engine import load_split
from training.net import NetConfig, PartNet, angular_error
from training.part_dataset import PartsDataset, manifest_data_hash

#: Learning rates of ``--lr-sweep`` (the paper's sweep, 1e-1 ... 1e-6).
SWEEP_LRS: tuple[float, ...] = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)


@dataclass
class TrainConfig:
    """One training run. Times in minutes; ``threads`` = 0 picks CPU cores / local processes."""

    data: str
    out: str = "runs/part-net"
    inputs: tuple[str, ...] = ("mask", "intensity", "depth", "normals")
    heads: tuple[str, ...] = ("full_part", "object_class", "reduced_part", "rotation")
    rotation_mode: str = "binned"
    rotation_bins: int = 36
    optimizer: str = "adam"
    lr: float = 1e-3
    momentum: float = 0.9
    weight_decay: float = 0.0
    batch_size: int = 128
    epochs: int = 30
    patience: int = 5
    plateau_patience: int = 1
    plateau_factor: float = 0.3
    seed: int = 0
    threads: int = 0
    workers: int = 0
    time_limit_min: float | None = None
    stat_samples: int = 5000
    max_train_parts: int | None = None
    max_val_parts: int | None = None
    jitter_shift: float = 0.0
    jitter_zoom: float = 0.0
    rotation_sigma: float = 0.0
    conv_channels: tuple[int, int] = (16, 32)
    hidden: int = 256
    dropout: float = 0.5
    command: str = field(default_factory=lambda: shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]]))

    def __post_init__(self) -> None:
        self.inputs, self.heads = tuple(self.inputs), tuple(self.heads)
        self.conv_channels = tuple(self.conv_channels)
        if self.optimizer not in ("adam", "sgd"):
            raise ValueError(f"optimizer must be 'adam' or 'sgd', got {self.optimizer!r}")
        if self.lr <= 0 or self.batch_size < 1 or self.epochs < 1 or self.patience < 1:
            raise ValueError("lr, batch_size, epochs and patience must be positive")
        if self.jitter_shift < 0 or self.jitter_zoom < 0 or self.rotation_sigma < 0:
            raise ValueError("jitter_shift, jitter_zoom and rotation_sigma must be >= 0")

    def net_config(self) -> NetConfig:
        return NetConfig(
            in_channels=len(expand_channels(self.inputs)),
            heads=self.heads,
            rotation_mode=self.rotation_mode,
            rotation_bins=self.rotation_bins,
            conv_channels=self.conv_channels,
            hidden=self.hidden,
            dropout=self.dropout,
        )


def head_losses(
    logits: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], cfg: NetConfig, rotation_sigma: float = 0.0
) -> dict:
    """Per-head mean losses (scalars) of a batch; ``rotation_sigma`` > 0 (degrees): binned rotation
    against :func:`training.augment.soft_rotation_targets` instead of the one-hot bin."""
    losses = {}
    for head, out in logits.items():
        if head == "rotation" and cfg.rotation_mode == "regression":
            losses[head] = angular_error(out[:, 0], targets["rotation"]).mean() / 180.0
        elif head == "rotation" and rotation_sigma > 0:
            soft = soft_rotation_targets(targets["rotation"], cfg.rotation_bins, rotation_sigma)
            losses[head] = F.cross_entropy(out, soft)
        elif head == "rotation":
            losses[head] = F.cross_entropy(out, targets["rotation_bin"])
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


def train(cfg: TrainConfig, resume: bool = False) -> dict:
    """Train, checkpoint every epoch into ``cfg.out``; return a summary (best val loss, epochs, speed)."""
    t_start = time.monotonic()
    rank, world, local_world = _world()
    torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // local_world))
    torch.manual_seed(cfg.seed)
    out = Path(cfg.out)
    ckpt_path = out / "ckpt.pt"
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    say = print if rank == 0 else (lambda *a, **k: None)

    # --- data and normalisation statistics ---------------------------------------------------------
    channels = expand_channels(cfg.inputs)
    net_cfg = cfg.net_config()
    state = torch.load(ckpt_path, weights_only=False) if resume else None
    train_ds = PartsDataset(
        load_split(Path(cfg.data), "train"),
        channels,
        rotation_bins=cfg.rotation_bins,
        jitter=(cfg.jitter_shift, cfg.jitter_zoom),
        seed=cfg.seed,
    )
    if state is not None:
        mean, scale = np.asarray(state["mean"], np.float32), np.asarray(state["scale"], np.float32)
    else:
        mean, scale = train_ds.statistics(cfg.stat_samples, cfg.seed)
    train_ds.mean, train_ds.scale = mean, scale
    val_ds = PartsDataset(load_split(Path(cfg.data), "val"), channels, mean, scale, cfg.rotation_bins)
    train_set = _subset(train_ds, cfg.max_train_parts, cfg.seed)
    val_set = _subset(val_ds, cfg.max_val_parts, cfg.seed)
    if len(train_set) == 0 or len(val_set) == 0:
        raise ValueError(f"{cfg.data}: the train and val splits need at least one part each")
    sampler = DistributedSampler(train_set, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed)
    loader = _batches(train_set, sampler, cfg.batch_size, cfg.workers)

    # --- model, optimiser, schedule ---------------------------------------------------------------
    net = PartNet(net_cfg)
    model = DistributedDataParallel(net) if world > 1 else net
    if cfg.optimizer == "adam":
        optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    else:
        optimizer = torch.optim.SGD(net.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, factor=cfg.plateau_factor, patience=cfg.plateau_patience
    )
    epoch, best_val, bad_epochs, history = 0, math.inf, 0, []
    best_model = {k: v.clone() for k, v in net.state_dict().items()}
    if state is not None:
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        epoch, best_val, bad_epochs = state["epoch"], state["best_val"], state["bad_epochs"]
        best_model, history = state["best_model"], state["history"]
        say(f"resumed {ckpt_path} after epoch {epoch}, best val loss {best_val:.4f}")
    say(
        f"train {len(train_set)} parts, val {len(val_set)} parts, channels {list(channels)}, heads "
        f"{list(cfg.heads)}, {world} process(es) x {torch.get_num_threads()} thread(s)"
    )

    # --- the loop ---------------------------------------------------------------------------------
    limit_s = cfg.time_limit_min * 60 if cfg.time_limit_min else math.inf
    val_s, stopped, speed = 0.0, None, 0.0
    while epoch < cfg.epochs and stopped is None:
        sampler.set_epoch(epoch)
        train_ds.set_epoch(epoch)
        torch.manual_seed(cfg.seed + 1000 * epoch + rank)  # dropout masks: reproducible per epoch and rank
        model.train()
        t_epoch, seen, sums = time.monotonic(), 0, {}
        bar = tqdm(
            loader,
            desc=f"epoch {epoch + 1}/{cfg.epochs}",
            disable=rank != 0,
            mininterval=1.0 if sys.stderr.isatty() else 30.0,
            dynamic_ncols=True,
        )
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

            out_of_time = torch.tensor([time.monotonic() - t_start + val_s > limit_s])
            if world > 1:
                dist.broadcast(out_of_time, 0)
            if out_of_time.item():
                stopped = "time_limit"
                break
        bar.close()
        epoch += 1

        t_val = time.monotonic()
        val = validate(net, val_set, cfg, rank, world)
        val_s = time.monotonic() - t_val
        scheduler.step(val["loss"])
        if math.isfinite(val["loss"]) and val["loss"] < best_val:
            best_val, bad_epochs = val["loss"], 0
            best_model = {k: v.clone() for k, v in net.state_dict().items()}
        else:
            bad_epochs += 1
        train_metrics = {f"train_{k}": v / max(seen, 1) for k, v in sums.items()}
        record = {"epoch": epoch, "lr": optimizer.param_groups[0]["lr"], "samples_per_s": speed}
        record |= train_metrics | {f"val_{k}": v for k, v in val.items()}
        record |= {"epoch_s": time.monotonic() - t_epoch, "val_s": val_s}
        history.append(record)
        if bad_epochs >= cfg.patience:
            stopped = "early_stopping"
        elif epoch >= cfg.epochs:
            stopped = stopped or "epochs"
        accs = " ".join(f"{h} {val[h]:.3f}" for h in cfg.heads if h in val)
        rot = f" rot_err {val['rotation_error']:.1f}deg" if "rotation_error" in val else ""
        elapsed = time.monotonic() - t_start
        remaining = 0.0 if stopped else min((cfg.epochs - epoch) * (time.monotonic() - t_epoch), limit_s - elapsed)
        say(
            f"epoch {epoch}: train loss {train_metrics['train_loss']:.4f} val loss {val['loss']:.4f} "
            f"acc {accs}{rot} | {speed:.0f} samples/s, lr {record['lr']:.1e}, "
            f"elapsed {_fmt_time(elapsed)}, ETA {_fmt_time(remaining)}"
            + (f" | best {best_val:.4f}" if bad_epochs else " | new best")
        )
        if rank == 0:
            _save(
                ckpt_path,
                {
                    "model": net.state_dict(),
                    "best_model": best_model,
                    "optimizer": optimizer.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "epoch": epoch,
                    "best_val": best_val,
                    "bad_epochs": bad_epochs,
                    "history": history,
                    "config": asdict(cfg),
                    "net_config": net_cfg.to_dict(),
                    "channels": list(channels),
                    "mean": np.asarray(mean).tolist(),
                    "scale": np.asarray(scale).tolist(),
                    "data_hash": manifest_data_hash(cfg.data),
                    "stopped": stopped,
                },
            )
            with open(out / "log.jsonl", "a") as log:
                log.write(json.dumps(record) + "\n")
    if world > 1:
        dist.barrier()
    summary = {
        "rank": rank,
        "world_size": world,
        "checkpoint": str(ckpt_path),
        "best_val_loss": best_val,
        "epochs": epoch,
        "stopped": stopped,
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
