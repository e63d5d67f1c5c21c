"""A run's curves as TensorBoard event files, so that ``tensorboard --logdir runs/`` shows them.

    board = TensorBoardLog(out_dir, episodes=run.episodes)
    board.episode(log, last)    # after each episode; a point every ``every`` episodes
    board.throughput(row)       # a Ray run's throughput row (steps/s, updates/s, policy lag)
    board.point(log, last)      # a point now (a checkpoint, the run's end), if not drawn
    board.close()               # flushes; the next write would open a new file

Everything is drawn against the episode number, the step of ``metrics.csv``.  A point
holds the moving window's win rates, the window's means of each team's return, kills and
episode length, and each team's latest learner metrics (what its algorithm reports:
losses, MASAC's temperature, MADDPG's noise, PPO's KL and entropy).  ``every`` keeps a run
at about ``POINTS`` points per curve (TensorBoard keeps 1000 per tag when it loads),
whatever its budget.

A resumed run's file starts with a purge at the first episode past its checkpoint, so
TensorBoard drops what the interrupted run wrote beyond it, as ``metrics.csv`` does.
torch writes the files (``torch.utils.tensorboard``, on the ``tensorboard`` package).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents import run_folder

if TYPE_CHECKING:
    from agents.metrics import EpisodeLog

POINTS = 1000  # points per curve a run writes, at most (plus its last episode)
FLUSH_S = 10  # a crashed run loses at most this many seconds of curves

# throughput.csv's column -> the tag it is drawn under
THROUGHPUT_TAGS = {
    "env_steps_per_s": "throughput/env_steps_per_s",
    "transitions_per_s": "throughput/transitions_per_s",
    "red_updates_per_s": "throughput/red_updates_per_s",
    "blue_updates_per_s": "throughput/blue_updates_per_s",
    "workers": "throughput/workers",
    "policy_lag_p50": "policy_lag/p50",
    "policy_lag_p95": "policy_lag/p95",
    "red_samples_per_insert": "replay/red_samples_per_insert",
    "blue_samples_per_insert": "replay/blue_samples_per_insert",
}


def every_for(episodes: int) -> int:
    """Episodes between two points for a run of ``episodes``."""
    return max(1, math.ceil(episodes / POINTS))


def window_scalars(log: EpisodeLog) -> dict[str, float]:
    """The point of the log's latest episode: the window's rates and means."""
    recent = log.history[-log.window :]
    n = len(recent)
    rates = log.rates()
    return {
        "win_rate/red": rates["red"],
        "win_rate/blue": rates["blue"],
        "win_rate/draw": rates["draw"],
        "reward/red_mean": sum(r.red_return for r in recent) / n,
        "reward/blue_mean": sum(r.blue_return for r in recent) / n,
        "kills/red_mean": sum(r.red_kills for r in recent) / n,
        "kills/blue_mean": sum(r.blue_kills for r in recent) / n,
        "episode/length_mean": sum(r.length for r in recent) / n,
        "episode/env_steps": float(recent[-1].env_steps),
    }


def learner_scalars(last_metrics: Mapping[str, Mapping[str, Any]]) -> dict[str, float]:
    """Each team's latest learner metrics as ``learner/<team>_<name>``: whatever its
    algorithm reports (critic and actor losses, MASAC's temperature, MADDPG's noise, PPO's
    value loss, KL and entropy), finite numbers only."""
    return {
        f"learner/{team}_{name}": float(value)
        for team, metrics in last_metrics.items()
        for name, value in metrics.items()
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    }


class TensorBoardLog:
    """The event files of one run folder (``tensorboard/`` in it), opened at the first write."""

    def __init__(self, out_dir: Path, episodes: int) -> None:
        self.folder = out_dir / run_folder.TENSORBOARD
        self.every = every_for(episodes)
        self.limit = episodes
        self.purge_step: int | None = None
        self.last_point = 0  # the episode of the latest point written
        self._writer: Any = None

    def resume_after(self, episodes: int) -> None:
        """Continue after a checkpoint of ``episodes``: later points of an earlier file go."""
        self.close()
        self.purge_step = episodes + 1
        self.last_point = 0

    def _open(self) -> Any:
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(
                log_dir=str(self.folder), purge_step=self.purge_step, flush_secs=FLUSH_S
            )
            self.purge_step = None  # the purge goes into the file opened after the resume only
        return self._writer

    def episode(self, log: EpisodeLog, last_metrics: Mapping[str, Mapping[str, Any]]) -> None:
        """A point at the log's latest episode, when it is one of every ``every`` or the last:
        the window's rates and means, and each team's latest learner metrics."""
        n = log.episodes
        if n % self.every == 0 or n >= self.limit:
            self.point(log, last_metrics)

    def point(self, log: EpisodeLog, last_metrics: Mapping[str, Mapping[str, Any]]) -> None:
        """A point at the log's latest episode, unless it has one: also where a run stops
        early or saves a checkpoint, so its last episode is always drawn."""
        n = log.episodes
        if n == 0 or n == self.last_point:
            return
        self.scalars({**window_scalars(log), **learner_scalars(last_metrics)}, n)
        self.last_point = n

    def throughput(self, row: Mapping[str, float]) -> None:
        """A Ray run's throughput row, at the episode it was measured at."""
        values = {tag: float(row[col]) for col, tag in THROUGHPUT_TAGS.items() if col in row}
        self.scalars({t: v for t, v in values.items() if not math.isnan(v)}, int(row["episodes"]))

    def scalars(self, values: Mapping[str, float], step: int) -> None:
        """Write ``values`` (tag -> number) at episode ``step``."""
        writer = self._open()
        for tag, value in values.items():
            writer.add_scalar(tag, value, global_step=step)

    def flush(self) -> None:
        """Write what is buffered (at each checkpoint: a crash then loses nothing before it)."""
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        """Flush and close the open file, if any."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
