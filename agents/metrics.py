"""Per-episode training records, the moving win-rate window, and the metrics CSV."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, fields
from pathlib import Path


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
        self.path = out_dir / "metrics.csv"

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


def read_metrics(path: Path) -> list[dict[str, float]]:
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
