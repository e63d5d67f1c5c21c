"""Per-episode training records, the moving win-rate window, and the metrics CSV."""

from __future__ import annotations

import csv
import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

from agents import run_folder

if TYPE_CHECKING:
    from agents.rollout import EpisodeResult

LEARNER_STATS = ("critic_loss", "actor_loss", "alpha", "noise_std")


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode; win rates are over the last ``metrics_window`` episodes."""

    episode: int
    env_steps: int
    length: int
    red_outcome: int  # +1 win, 0 draw, -1 loss
    blue_outcome: int
    red_return: float  # the team's total reward over the episode (all its UAVs)
    blue_return: float
    red_kills: int
    blue_kills: int
    red_win_rate: float
    blue_win_rate: float
    draw_rate: float
    red_critic_loss: float = math.nan
    red_actor_loss: float = math.nan
    red_alpha: float = math.nan
    red_noise_std: float = math.nan
    blue_critic_loss: float = math.nan
    blue_actor_loss: float = math.nan
    blue_alpha: float = math.nan
    blue_noise_std: float = math.nan


COLUMNS = tuple(f.name for f in fields(EpisodeRecord))


def window_rates(outcomes: Iterable[tuple[int, int]]) -> dict[str, float]:
    """Win rates of red and blue and the draw rate over (red, blue) outcome pairs."""
    reds = [r for r, _ in outcomes]
    if not reds:
        return {"red": 0.0, "blue": 0.0, "draw": 0.0}
    n = len(reds)
    return {
        "red": sum(r == 1 for r in reds) / n,
        "blue": sum(r == -1 for r in reds) / n,
        "draw": sum(r == 0 for r in reds) / n,
    }


class MetricsWriter:
    """Appends records to ``metrics.csv`` in a run folder (header written once)."""

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / run_folder.METRICS

    def write(self, record: EpisodeRecord) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists()
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            if new:
                w.writeheader()
            w.writerow(asdict(record))

    def rewrite(self, records: Iterable[EpisodeRecord]) -> None:
        """Replace the file with exactly ``records`` (after a resume: rows past the checkpoint
        were written by the interrupted run and are dropped)."""
        if self.path.exists():
            self.path.unlink()
        for record in records:
            self.write(record)


class EpisodeLog:
    """Numbers finished episodes, keeps the moving window and the history, writes the CSV.

    ``add`` refuses episodes past ``limit``: a run ends at exactly its episode budget, however
    many battles finish in its last step.
    """

    def __init__(self, limit: int, window: int, out_dir: Path | None = None) -> None:
        self.limit = limit
        self.window = window
        self.episodes = 0
        self.recent: deque[tuple[int, int]] = deque(maxlen=window)
        self.history: list[EpisodeRecord] = []
        self.writer = MetricsWriter(out_dir) if out_dir is not None else None

    @property
    def full(self) -> bool:
        return self.episodes >= self.limit

    def add(
        self,
        result: EpisodeResult,
        env_steps: int,
        stats: Mapping[str, Mapping[str, float]],
    ) -> EpisodeRecord | None:
        """Record one finished episode; ``stats[team]`` holds the team's last learner metrics."""
        if self.full:
            return None
        self.recent.append((result.red_outcome, result.blue_outcome))
        rates = window_rates(self.recent)
        self.episodes += 1
        learner = {
            f"{team}_{k}": float(stats.get(team, {}).get(k, math.nan))
            for team in ("red", "blue")
            for k in LEARNER_STATS
        }
        rec = EpisodeRecord(
            episode=self.episodes,
            env_steps=env_steps,
            red_win_rate=rates["red"],
            blue_win_rate=rates["blue"],
            draw_rate=rates["draw"],
            # the league member blue played is the league's to count (agents.league)
            **{k: v for k, v in asdict(result).items() if k != "opponent"},
            **learner,  # type: ignore[arg-type]
        )
        self.history.append(rec)
        if self.writer is not None:
            self.writer.write(rec)
        return rec

    def rates(self) -> dict[str, float]:
        return window_rates(self.recent)

    def restore(self, history: Iterable[EpisodeRecord], recent: Iterable[tuple[int, int]]) -> None:
        """Continue after a checkpoint: its history replaces the CSV's rows."""
        self.history = list(history)
        self.episodes = len(self.history)
        self.recent = deque(recent, maxlen=self.window)
        if self.writer is not None:
            self.writer.rewrite(self.history)


def read_metrics(path: Path) -> list[dict[str, float]]:
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
