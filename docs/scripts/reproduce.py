"""Reproduce the paper's runs over several seeds and draw its Figures 5-8 with seed bands.

    .venv/bin/python docs/scripts/reproduce.py train --episodes 6000 --seeds 0 1 2 --out runs/repro
    .venv/bin/python docs/scripts/reproduce.py figures --runs runs/repro --out docs/figures

``train`` runs, one after another through the Ray pipeline (``swarm train``, an embedded
local Ray per run), every setup of ``SETUPS`` for every seed into ``OUT/<setup>-s<seed>``:

* ``paper-maddpg``: MADDPG red and blue (Table 1);
* ``paper-masac``: MASAC red and blue;
* ``masac-vs-maddpg``: MASAC red against MADDPG blue, and ``maddpg-vs-masac``: the same
  algorithms on swapped sides (the map is not symmetric: red spawns west, blue east).

A folder that already holds a finished run (a ``summary.json`` with every episode) is
skipped and an unfinished one resumes from its latest checkpoint, so an interrupted
reproduction continues where it stopped.  ``figures`` reads every run's
``metrics.csv`` and writes, per setup, the mean reward of both teams against episode
(Figures 5 and 7) and the win rate of each team against episode (Figures 6 and 8): the mean
over seeds of each curve (smoothed over the run's window), with a band from the lowest to
the highest seed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from agents import run_folder

ROOT = Path(__file__).resolve().parents[2]
SWARM = Path(sys.executable).parent / "swarm"
SETUPS = ("paper-maddpg", "paper-masac", "masac-vs-maddpg", "maddpg-vs-masac")
RED, BLUE, GREY = "#d43c3c", "#3c78e6", "#888888"


def setup_config(setup: str, episodes: int, seed: int) -> dict[str, Any]:
    from agents.run_config import preset

    if setup == "maddpg-vs-masac":
        base = preset("masac-vs-maddpg").model_dump(mode="json")
        base["red"], base["blue"] = base["blue"], base["red"]
    else:
        base = preset(setup).model_dump(mode="json")
    base.update(name=f"{setup}-s{seed}", episodes=episodes, seed=seed)
    return base


def finished(folder: Path, episodes: int) -> bool:
    """The run in ``folder`` reached ``episodes`` (a crashed run may leave a short summary)."""
    summary = folder / run_folder.SUMMARY
    if not summary.is_file():
        return False
    s = json.loads(summary.read_text())
    return int(s["episodes"]) >= episodes and not s.get("stopped_reason")


def train(args: argparse.Namespace) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        for setup in args.setups:
            folder = args.out / f"{setup}-s{seed}"
            if finished(folder, args.episodes):
                print(f"{folder}: done already", flush=True)
                continue
            cfg = args.out / f"{setup}-s{seed}.json"
            cfg.write_text(json.dumps(setup_config(setup, args.episodes, seed), indent=2))
            cmd = [str(SWARM), "train", "--config", str(cfg), "--out", str(folder), "--quiet"]
            if run_folder.latest(folder) is not None:
                cmd.append("--resume")
            print(" ".join(cmd), flush=True)
            done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            tail = (done.stdout + done.stderr).strip().splitlines()[-3:]
            print("\n".join(f"  {line}" for line in tail), flush=True)
            if done.returncode != 0:
                return done.returncode
    return 0


def _curves(folders: list[Path], column: str, window: int) -> tuple[np.ndarray, np.ndarray]:
    from agents.metrics import read_metrics
    from agents.plots import smooth

    series = []
    for folder in folders:
        rows = read_metrics(folder / run_folder.METRICS)
        values = [r[column] for r in rows]
        series.append(smooth(values, window) if column.endswith("return") else np.asarray(values))
    n = min(len(s) for s in series)
    return np.arange(1, n + 1), np.stack([s[:n] for s in series])


def _band(ax: Any, x: np.ndarray, ys: np.ndarray, color: str, label: str) -> None:
    ax.plot(x, ys.mean(axis=0), color=color, label=f"{label} (mean of {len(ys)} seeds)")
    ax.fill_between(x, ys.min(axis=0), ys.max(axis=0), color=color, alpha=0.2, linewidth=0)


def figures(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args.out.mkdir(parents=True, exist_ok=True)
    written = []
    for setup in SETUPS:
        folders = sorted(
            f for f in args.runs.glob(f"{setup}-s*") if (f / run_folder.METRICS).is_file()
        )
        if not folders:
            continue
        cfg = json.loads((folders[0] / run_folder.CONFIG).read_text())
        window = int(cfg.get("metrics_window", 100))
        red, blue = cfg["red"]["kind"].upper(), cfg["blue"]["kind"].upper()
        title = f"{setup}: red {red} vs blue {blue}"
        for kind, columns in (
            ("reward", (("red_return", RED, "red"), ("blue_return", BLUE, "blue"))),
            (
                "win_rate",
                (
                    ("red_win_rate", RED, "red wins"),
                    ("blue_win_rate", BLUE, "blue wins"),
                    ("draw_rate", GREY, "draws"),
                ),
            ),
        ):
            fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=110)
            for column, color, label in columns:
                x, ys = _curves(folders, column, window)
                _band(ax, x, ys, color, label)
            ax.set_xlabel("episode")
            ax.set_ylabel(
                f"team reward per episode (mean over {window})"
                if kind == "reward"
                else f"rate over the last {window} episodes"
            )
            ax.set_title(title, fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            path = args.out / f"repro-{setup}-{kind}.png"
            fig.savefig(path)
            plt.close(fig)
            written.append(path)
    for path in written:
        print(path)
    return 0 if written else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    t = sub.add_parser("train", help="run every setup for every seed")
    t.add_argument("--episodes", type=int, default=6000)
    t.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    t.add_argument("--setups", nargs="+", choices=SETUPS, default=list(SETUPS))
    t.add_argument("--out", type=Path, default=ROOT / "runs" / "repro")
    f = sub.add_parser("figures", help="Figures 5-8 with seed bands from the runs")
    f.add_argument("--runs", type=Path, default=ROOT / "runs" / "repro")
    f.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args(argv)
    return train(args) if args.what == "train" else figures(args)


if __name__ == "__main__":
    sys.exit(main())
