"""Large teams: the batched core at 20 vs 20 and 64 vs 64 beside VMAS at the same agent count.

Rows (agent-steps/s, random actions from a pre-drawn pool, as ``bench_env``):

* ``core_20v20``: ``ScenarioConfig(n_red=20, n_blue=20)``, every UAV observed (K = 20 slots).
* ``core_64v64_k8``: 64 vs 64 with ``obs_k=8`` (each UAV observes its nearest 8 allies and 8
  enemies, 138 features), the configuration issue 19 asks for.
* ``core_64v64``: 64 vs 64 with every UAV in a slot (1,027 features per UAV).
* ``vmas_64v64``: VMAS ``simple_tag`` with 64 good agents and 64 adversaries (128 agents, as
  our 64 vs 64), the same number of environments as our battles.

The core runs on one thread (numpy); VMAS on torch's threads (``--torch-threads``).  The
ratio is core 64 vs 64 (k = 8) over VMAS at 128 agents.

    python -m benchmarks.bench_scale [--seconds S] [--warmup W] [--json PATH]
"""

from __future__ import annotations

import argparse
import datetime
import functools
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from benchmarks.bench_env import (
    Ratio,
    Spec,
    Stepper,
    add_torch_threads,
    core_stepper,
    machine,
    measure_all,
    ratios,
    vmas_stepper,
    write_json,
)
from envs.config import ScenarioConfig

BATTLES = 64  # battles (and VMAS envs) per call at 64 vs 64: 8,192 agents a call
RATIOS = (
    Ratio("core 64v64 (k=8) / VMAS simple_tag 128 agents", "core_64v64_k8", "vmas_64v64", 1.0),
)


def core_row(cfg: ScenarioConfig, battles: int) -> tuple[Stepper, dict[str, Any]]:
    fields = cfg.model_dump(include={"n_red", "n_blue", "obs_k"})
    return core_stepper(battles, cfg=cfg), {"scenario": fields, "autoreset": True}


def specs(torch_threads: int | None = None) -> list[Spec]:
    c20 = ScenarioConfig(n_red=20, n_blue=20)
    c64k = ScenarioConfig(n_red=64, n_blue=64, obs_k=8)
    c64 = ScenarioConfig(n_red=64, n_blue=64)
    return [
        Spec(
            "core_20v20", "core 20v20 B=256", 256, functools.partial(core_row, c20, 256), agents=40
        ),
        Spec(
            "core_64v64_k8",
            f"core 64v64 k=8 B={BATTLES}",
            BATTLES,
            functools.partial(core_row, c64k, BATTLES),
            agents=128,
        ),
        Spec(
            "core_64v64",
            f"core 64v64 all slots B={BATTLES}",
            BATTLES,
            functools.partial(core_row, c64, BATTLES),
            agents=128,
        ),
        Spec(
            "vmas_64v64",
            f"VMAS simple_tag 64+64 ({BATTLES})",
            BATTLES,
            functools.partial(vmas_stepper, BATTLES, torch_threads, 0, 64),
            peer=True,
            agents=128,
        ),
    ]


def run(
    seconds: float = 5.0,
    warmup: float = 1.0,
    *,
    torch_threads: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    rows, missing = measure_all(specs(torch_threads), seconds, warmup, progress)
    return {
        "benchmark": "scale",
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": machine(),
        "seconds": seconds,
        "warmup": warmup,
        "rows": [asdict(r) for r in rows],
        "ratios": ratios(rows, RATIOS),
        "missing": missing,
    }


def format_report(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        f"large teams, {report['date']}, {m['nproc']} x {m['cpu_model']}, "
        f"{report['seconds']:g} s per row after {report['warmup']:g} s warm-up",
        "",
        f"| {'benchmark':<34} | {'batch':>5} | {'agents':>6} | {'agent-steps/s':>14} |",
        f"|{'-' * 36}|{'-' * 6}:|{'-' * 7}:|{'-' * 15}:|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['label']:<34} | {r['batch']:>5} | {r['agents']:>6} "
            f"| {r['agent_steps_per_s']:>14,.0f} |"
        )
    lines.append("")
    for q in report["ratios"]:
        value = "n/a" if q["value"] is None else f"{q['value']:,.2f}x"
        lines.append(f"{q['name']:<48} {value:>10}  target >= {q['target']:g}x  {q['verdict']}")
    lines += [f"skipped: {msg}" for msg in report["missing"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="timed budget per row (s)")
    ap.add_argument("--warmup", type=float, default=1.0, help="warm-up per row (s)")
    ap.add_argument("--json", type=Path, default=None, help="also write the report here")
    add_torch_threads(ap)
    args = ap.parse_args(argv)
    report = run(args.seconds, args.warmup, torch_threads=args.torch_threads, progress=print)
    print(format_report(report))
    if args.json is not None:
        write_json(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
