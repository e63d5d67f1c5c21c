"""What 70% wins against tactical would take: battles as a race of two kill counts.

    python docs/scripts/kill_race.py docs/figures/league-teacher-shots.jsonl ... [--target 0.7]

Almost every battle against tactical runs to the 100-step limit, where the side with more UAVs
left wins (``timeout_rule="survivors"``), and almost every UAV that goes down is shot down.
So a battle is close to a race of two counts: the missiles red hits and the missiles blue
hits.  Model each as an independent Poisson count with the mean measured over the battles
(``onpolicy.py shots`` rows: ``team.red.hit`` and ``team.blue.hit`` over the row's battles)
and the model gives W/D/L: P(red's count exceeds blue's), P(equal), P(less).  For each row
this prints that prediction beside the W/D/L the battles gave, and, at the blue kill rate the
row measured, the red kill rate the model needs for ``--target`` wins (and, at red's rate,
the most blue may kill for it).  Where prediction and battles agree, the model says what a
team must change to win more: its kills and the kills it concedes, not how it converts a
lead into an outcome.  Counts are summed to ``TAIL``: right for the rates of these battles
(below 3 a side), not for means near it.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

TAIL = 40  # counts beyond this carry no mass at the rates of a 5 vs 5 battle


def poisson(mean: float, n: int = TAIL) -> list[float]:
    """P(K = k) for k = 0..n-1 of a Poisson count with ``mean``."""
    out, p = [], math.exp(-mean)
    for k in range(n):
        out.append(p)
        p *= mean / (k + 1)
    return out


def race(red: float, blue: float) -> tuple[float, float, float]:
    """(win, draw, loss) of red when red's and blue's kills are independent Poisson counts
    with means ``red`` and ``blue``: red wins when it kills more."""
    pr, pb = poisson(red), poisson(blue)
    below = 0.0  # P(blue's count < k), accumulated along k
    win = draw = 0.0
    for k in range(TAIL):
        win += pr[k] * below
        draw += pr[k] * pb[k]
        below += pb[k]
    return win, draw, 1.0 - win - draw


def needed(blue: float, target: float) -> float:
    """The least red kill rate at which ``race`` gives red ``target`` wins (bisection)."""
    lo, hi = 0.0, 20.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if race(mid, blue)[0] < target else (lo, mid)
    return hi


def conceded(red: float, target: float) -> float | None:
    """The most blue kills a battle at which red's rate ``red`` still wins ``target`` of the
    battles in ``race``; None where not even a blue that never hits gives that."""
    if race(red, 0.0)[0] < target:
        return None
    lo, hi = 0.0, red
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if race(red, mid)[0] >= target else (lo, mid)
    return lo


def rows_of(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """Each line's red team, and the rung against itself once (every file of the validation
    battles repeats it: ``onpolicy.py shots`` beside each run, ``shot_probe`` as a variant)."""
    out: list[dict[str, Any]] = []

    def add(label: str, team: dict[str, Any]) -> None:
        if not any(r["label"] == label for r in out):
            out.append({"label": label, **team})

    for path in paths:
        for line in path.read_text().splitlines():
            row = json.loads(line)
            itself = f"{row['opponent']} (itself)"
            red = row.get("run") or row["red"]
            add(itself if red == row["opponent"] else red, row["team"])
            if "rung_against_itself" in row:
                add(itself, row["rung_against_itself"])
    return out


def analyse(row: dict[str, Any], target: float) -> dict[str, Any]:
    """The model's W/D/L for one row beside the battles', and the red rate ``target`` needs."""
    battles = sum(row["red_wdl"])
    red, blue = row["red"]["hit"] / battles, row["blue"]["hit"] / battles
    win, draw, loss = race(red, blue)
    return {
        "label": row["label"],
        "battles": battles,
        "red_kills": red,
        "blue_kills": blue,
        "model_wdl": [win, draw, loss],
        "battle_wdl": [x / battles for x in row["red_wdl"]],
        "red_kills_needed": needed(blue, target),
        "blue_kills_allowed": conceded(red, target),
    }


def table(results: Sequence[dict[str, Any]], target: float) -> str:
    lines = [
        f"| red | battles | red's kills a battle | blue's | model W/D/L | battles' W/D/L "
        f"| red's kills for {target:.0%} wins | or blue's at most |",
        "|---|---:|---:|---:|---|---|---:|---:|",
    ]
    for r in results:
        model = "/".join(f"{x:.1%}" for x in r["model_wdl"])
        seen = "/".join(f"{x:.1%}" for x in r["battle_wdl"])
        allowed = "-" if r["blue_kills_allowed"] is None else f"{r['blue_kills_allowed']:.2f}"
        lines.append(
            f"| {r['label']} | {r['battles']} | {r['red_kills']:.2f} | {r['blue_kills']:.2f} "
            f"| {model} | {seen} | {r['red_kills_needed']:.2f} | {allowed} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("jsonl", nargs="+", type=Path, help="rows of onpolicy.py shots or shot_probe")
    ap.add_argument("--target", type=float, default=0.7, help="win rate asked of red")
    args = ap.parse_args(argv)
    results = [analyse(r, args.target) for r in rows_of(args.jsonl)]
    print(table(results, args.target))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
