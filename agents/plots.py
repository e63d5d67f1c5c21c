"""Training curves from a run's ``metrics.csv``, in the form of the paper's Figures 5-8.

  * mean reward of the two teams against episode (Figures 5 and 7), smoothed over a window;
  * win rate of red and blue (and the draw rate) against episode (Figures 6 and 8).

Each figure is a PNG drawn with matplotlib's non-interactive backend.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from agents import run_folder
from agents.metrics import read_metrics

RED, BLUE, GREY = "#d43c3c", "#3c78e6", "#888888"


def smooth(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing moving average (the first points average what exists so far)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    idx = np.arange(1, x.size + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def _figure():  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(6.4, 3.8), dpi=110)


def _save(fig, ax, path: Path) -> Path:  # type: ignore[no-untyped-def]
    """Grid, legend, layout; write the PNG and free the figure (pyplot keeps it otherwise)."""
    import matplotlib.pyplot as plt

    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def reward_figure(
    rows: list[dict[str, float]], path: Path, *, window: int = 100, title: str = ""
) -> Path:
    """Mean episode reward of each team (its UAVs' total) against episode."""
    fig, ax = _figure()
    ep = [r["episode"] for r in rows]
    ax.plot(ep, smooth([r["red_return"] for r in rows], window), color=RED, label="red")
    ax.plot(ep, smooth([r["blue_return"] for r in rows], window), color=BLUE, label="blue")
    mean = [(r["red_return"] + r["blue_return"]) / 2 for r in rows]
    ax.plot(ep, smooth(mean, window), color=GREY, ls="--", label="mean of both teams")
    ax.set(xlabel="episode", ylabel=f"team reward ({window}-episode mean)", title=title)
    return _save(fig, ax, path)


def win_rate_figure(rows: list[dict[str, float]], path: Path, *, title: str = "") -> Path:
    """Moving win rates of red and blue and the draw rate against episode."""
    fig, ax = _figure()
    ep = [r["episode"] for r in rows]
    ax.plot(ep, [r["red_win_rate"] for r in rows], color=RED, label="red wins")
    ax.plot(ep, [r["blue_win_rate"] for r in rows], color=BLUE, label="blue wins")
    ax.plot(ep, [r["draw_rate"] for r in rows], color=GREY, ls="--", label="draws")
    ax.set(xlabel="episode", ylabel="rate over the window", ylim=(0, 1), title=title)
    return _save(fig, ax, path)


def run_figures(run_dir: Path, *, title: str = "") -> list[Path]:
    """Both figures for a run folder, written next to its metrics."""
    rows = read_metrics(run_dir / run_folder.METRICS)
    return [
        reward_figure(rows, run_dir / "reward.png", title=title),
        win_rate_figure(rows, run_dir / "win_rate.png", title=title),
    ]
