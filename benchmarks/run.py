"""Run every benchmark and print its report: ``python -m benchmarks.run [--seconds S]``.

Peers (mpe2, vmas) are imported only by the rows that measure them; when one is missing its
rows are skipped, the ratios against it read ``n/a`` and a message names ``make bench``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks.bench_env import MISSING_HINT, add_torch_threads, write_json

# name -> module with run(seconds, warmup, progress=, torch_threads=) and format_report()
BENCHMARKS = {
    "env": "benchmarks.bench_env",
    "scale": "benchmarks.bench_scale",
    "networks": "benchmarks.bench_networks",
    "learner": "benchmarks.bench_learner",
    "ray": "benchmarks.bench_ray",
    "api": "benchmarks.bench_api",
    "crossplay": "benchmarks.bench_crossplay",
    "rollout": "benchmarks.bench_rollout",
    "onpolicy": "benchmarks.bench_onpolicy",
    "ppo": "benchmarks.bench_ppo",
    "types": "benchmarks.bench_types_cost",
    "league": "benchmarks.bench_league",
}


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description="Run all benchmarks and print their reports.")
    ap.add_argument("--seconds", type=float, default=5.0, help="timed budget per row (s)")
    ap.add_argument("--warmup", type=float, default=1.0, help="warm-up per row (s)")
    ap.add_argument("--json", type=Path, default=None, help="write {name: report} here")
    ap.add_argument(
        "--only",
        choices=sorted(BENCHMARKS),
        action="append",
        help="run only this benchmark (repeatable; default: all)",
    )
    add_torch_threads(ap)
    return ap.parse_args(argv)


def progress(msg: str) -> None:
    print(f"  {msg}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    reports: dict[str, Any] = {}
    for name, module_name in BENCHMARKS.items():
        if args.only and name not in args.only:
            continue
        module = importlib.import_module(module_name)
        print(f"== {name} ==", file=sys.stderr, flush=True)
        reports[name] = module.run(
            args.seconds, args.warmup, torch_threads=args.torch_threads, progress=progress
        )
        print(module.format_report(reports[name]), end="\n\n")
    missing = [msg for report in reports.values() for msg in report.get("missing", [])]
    if missing:
        print(
            f"Some peers are missing, so their rows were skipped and the ratios against them "
            f"read n/a: {MISSING_HINT}.",
            file=sys.stderr,
        )
    if args.json is not None:
        write_json(reports, args.json)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
