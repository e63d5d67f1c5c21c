"""A distributed run's throughput and policy lag, as rows the run folder and the API keep.

    meter = Throughput(out_dir)
    if meter.due(now):
        row = meter.add(now, episodes=..., env_steps=..., workers=..., updates=..., lag=...,
                        spi=...)           # appended to rows and to throughput.csv
    lag_stats(lags)                        # p50, p95 and max of the measured policy lags

A row's rates are over the time since the previous row (``report_every_s`` apart, or at
the end); ``THROUGHPUT_COLUMNS`` is the CSV header and what ``GET /runs/{id}/metrics``
serves as throughput series.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from agents import run_folder

THROUGHPUT_COLUMNS = (
    "time_s",
    "episodes",
    "env_steps",
    "workers",
    "env_steps_per_s",
    "transitions_per_s",
    "red_updates_per_s",
    "blue_updates_per_s",
    "policy_lag_p50",
    "policy_lag_p95",
    "red_samples_per_insert",
    "blue_samples_per_insert",
)


def lag_stats(lags: Iterable[int]) -> dict[str, float]:
    """Median, 95th percentile and maximum of policy lags (NaN when none was measured)."""
    a = np.fromiter(lags, dtype=np.float64)
    if a.size == 0:
        return {"p50": math.nan, "p95": math.nan, "max": math.nan}
    return {
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


class Throughput:
    """The run's throughput rows since it started; each new one is also a line of the CSV."""

    report_every_s = 2.0

    def __init__(self, out_dir: Path | None, updates: dict[str, int]) -> None:
        self.path = None if out_dir is None else out_dir / run_folder.THROUGHPUT
        self.rows: list[dict[str, float]] = []
        self.t0 = time.perf_counter()
        self._last = (self.t0, 0, 0, dict(updates))  # time, env steps, inserts, updates

    def due(self, now: float) -> bool:
        """Whether ``report_every_s`` has passed since the last row."""
        return now - self._last[0] >= self.report_every_s

    def add(
        self,
        now: float,
        *,
        episodes: int,
        env_steps: int,
        workers: int,
        updates: dict[str, int],
        lag: dict[str, float],
        spi: dict[str, dict[str, float]],
    ) -> dict[str, float]:
        """A new row of rates since the last one; ``spi`` is the replay's samples-per-insert
        report per team (empty without a replay)."""
        t_last, steps_last, trans_last, upd_last = self._last
        dt = max(now - t_last, 1e-9)
        inserted = int(sum(v["inserted"] for v in spi.values()) / max(1, len(spi)))
        row = {
            "time_s": now - self.t0,
            "episodes": episodes,
            "env_steps": env_steps,
            "workers": workers,
            "env_steps_per_s": (env_steps - steps_last) / dt,
            "transitions_per_s": (inserted - trans_last) / dt if spi else math.nan,
            "red_updates_per_s": (updates.get("red", 0) - upd_last.get("red", 0)) / dt,
            "blue_updates_per_s": (updates.get("blue", 0) - upd_last.get("blue", 0)) / dt,
            "policy_lag_p50": lag["p50"],
            "policy_lag_p95": lag["p95"],
            "red_samples_per_insert": spi.get("red", {}).get("held", math.nan),
            "blue_samples_per_insert": spi.get("blue", {}).get("held", math.nan),
        }
        self.rows.append(row)
        self._last = (now, env_steps, inserted, dict(updates))
        return row

    def write(self, row: dict[str, float]) -> None:
        """Append a row to the run folder's ``throughput.csv`` (with the header when new)."""
        if self.path is None:
            return
        new = not self.path.exists()
        with self.path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=THROUGHPUT_COLUMNS)
            if new:
                w.writeheader()
            w.writerow(row)
