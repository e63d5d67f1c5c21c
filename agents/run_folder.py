"""What a run folder holds and what its files are called: the one place that knows.

A run (``agents.run_loop``, single-process or on Ray) writes into its folder:

    config.json         the fully resolved run configuration
    metrics.csv         one row per episode (``agents.metrics``)
    throughput.csv      environment steps per second, workers, policy lag (Ray runs)
    summary.json        the run's end: episodes, steps, wall time, final win rates
    checkpoints/        ckpt-<episode, 8 digits>.pt (``agents.checkpoint``)
    replays/            battles rendered from checkpoints by the control plane
    tensorboard/        TensorBoard event files (``agents.tensorboard_log``)

Readers (the trainer's resume, the run host, the control plane's file routes, ``swarm
train --resume``, the docs scripts) find checkpoints with :func:`by_episode` and
:func:`latest`, never by globbing names themselves.  Nothing here imports torch.
"""

from __future__ import annotations

from pathlib import Path

CONFIG = "config.json"
METRICS = "metrics.csv"
THROUGHPUT = "throughput.csv"
SUMMARY = "summary.json"
CHECKPOINTS = "checkpoints"
REPLAYS = "replays"
TENSORBOARD = "tensorboard"  # event files (agents.tensorboard_log)
NAME_PATTERN = r"^ckpt-[0-9]{8}\.pt$"  # what the HTTP API accepts as a checkpoint's name


def file_name(episode: int) -> str:
    """The file name of the checkpoint saved at ``episode``: ``ckpt-00001000.pt``."""
    return f"ckpt-{episode:08d}.pt"


def path_for(run_dir: Path, episode: int) -> Path:
    """Where the run in ``run_dir`` keeps its checkpoint of ``episode``."""
    return run_dir / CHECKPOINTS / file_name(episode)


def episode_of(path: Path) -> int | None:
    """The episode in a checkpoint file name ``ckpt-00001000.pt``; None for other files."""
    stem = path.name.removesuffix(".pt")
    if path.suffix != ".pt" or not stem.startswith("ckpt-") or not stem[5:].isdigit():
        return None
    return int(stem[5:])


def by_episode(run_dir: Path) -> dict[int, Path]:
    """The run's checkpoints by the episode they were saved at, oldest first; other files in
    its checkpoint folder are not checkpoints."""
    folder = run_dir / CHECKPOINTS
    if not folder.is_dir():
        return {}
    found = ((episode_of(p), p) for p in folder.iterdir())
    return dict(sorted((e, p) for e, p in found if e is not None))


def latest(run_dir: Path) -> Path | None:
    """The run's newest checkpoint (the most episodes), or None before its first."""
    found = by_episode(run_dir)
    return found[max(found)] if found else None
