"""``part-train generate --engine ray``: the dataset's shards as Ray tasks, on this machine or a cluster.

Each missing shard is one Ray task that runs :func:`training.data_engine.generate` for that shard alone
(``shard=(number, total)``), so a shard's bytes are exactly the local run's for the same seed. A task whose worker
or node dies is retried (``max_retries``); shard files are written to a temporary name and renamed, so a killed
task leaves nothing half-written. Once every task is in, the driver writes the manifest
(:func:`training.data_engine.finalize`). ``out`` must be a folder every node sees (a shared filesystem).

Ray is imported only here, only when this engine is used (the optional extra ``.[scale]``).
"""

from __future__ import annotations

from pathlib import Path

from training import data_engine

#: Times a shard task is retried after its worker or node died.
MAX_RETRIES = 3


def _generate_one(out: str, settings: data_engine.Settings, number: int, total: int, frames: bool) -> None:
    """Ray task: write global shard ``number`` of ``total`` (the task that completes the set may also write the
    manifest, the same bytes the driver then writes)."""
    data_engine.generate(out, settings, workers=1, frames=frames, shard=(number, total), progress=False)


def generate_ray(
    out: str | Path,
    settings: data_engine.Settings,
    frames: bool = False,
    address: str | None = None,
    num_cpus: int | None = None,
    max_retries: int = MAX_RETRIES,
) -> dict:
    """Generate the dataset at ``out`` with one Ray task per missing shard (Ray started here with ``num_cpus``,
    or joined at ``address``; left running when already initialised) and return the manifest."""
    import ray

    from service.ray_batch import init_ray

    out = Path(out).resolve()
    data_engine._check_settings(out, settings)  # refuses a folder of other settings, as the local run does
    shards = data_engine.all_shards(settings)
    missing = [n for n, (split, k) in enumerate(shards) if not data_engine.shard_path(out, split, k).is_file()]
    if missing:
        init_ray(address, num_cpus)
        task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_generate_one)
        ray.get([task.remote(str(out), settings, n, len(shards), frames) for n in missing])
    return data_engine.finalize(out)
