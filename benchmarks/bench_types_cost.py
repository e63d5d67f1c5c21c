"""What UAV types cost the default scenario: the core's steps per second before and after them.

Issue 19 asks that heterogeneous types cost the default (single-type) scenario at most 10%
of its steps per second.  That is a comparison of the same scenario under two versions of
the simulator, so this benchmark runs ``envs`` as it was at three revisions, each in its own
process (``git archive`` of ``envs/`` into a temporary folder, first on ``PYTHONPATH``):

* ``before``: the parent of the commit that added types (``BEFORE``);
* ``types``: that commit (``TYPES``): the cost of the types alone;
* ``now``: this working tree, with every rule added since.

Each process steps the default 5 vs 5 ``ScenarioConfig()`` at ``batch`` battles (autoreset,
every rule and observation, a pre-drawn pool of random actions, one thread) for ``seconds``
after a warm-up and prints its agent-steps per second.  The three alternate ``repeats``
times and each keeps its best, since these machines are noisy.  (``bench_env``'s "core mixed
5v5" row is another question: what flying three types costs against one.)

    python -m benchmarks.bench_types_cost [--seconds S] [--repeats R] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from benchmarks.bench_env import machine, write_json

ROOT = Path(__file__).resolve().parents[1]
TYPES = "1608c91"  # "Heterogeneous UAV types (issue 19)"
BEFORE = f"{TYPES}~1"
TARGET = 0.9  # the types may cost the default scenario at most 10% of its steps per second

# Run in a fresh interpreter whose first path entry holds one revision's envs/.
SNIPPET = """
import json, sys, time
import numpy as np
import envs
from envs import core
from envs.config import ScenarioConfig
batch, seconds, warmup = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
cfg = ScenarioConfig()
rng = np.random.default_rng(0)
agents = cfg.n_red + cfg.n_blue
pool = rng.uniform(-1.0, 1.0, size=(8, batch, agents, core.ACTION_DIM))
state = core.reset(cfg, rng, batch)
def run(budget):
    global state
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < budget:
        state, _ = core.step(state, pool[calls % 8], cfg)
        calls += 1
    return calls, time.perf_counter() - t0
run(warmup)
calls, wall = run(seconds)
print(json.dumps({"envs": envs.__file__, "agent_steps_per_s": calls * batch * agents / wall}))
"""


def export(rev: str, into: Path) -> Path:
    """``envs/`` as it was at ``rev``, under ``into``."""
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "envs"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def measure(path: Path, batch: int, seconds: float, warmup: float) -> float:
    """Agent-steps per second of the envs/ under ``path`` (it must be the one imported)."""
    env = {**os.environ, "PYTHONPATH": str(path), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", SNIPPET, str(batch), str(seconds), str(warmup)],
        check=True,
        capture_output=True,
        text=True,
        env=env,
        cwd=path,
    )
    row = json.loads(out.stdout.strip().splitlines()[-1])
    if not Path(row["envs"]).resolve().is_relative_to(path.resolve()):
        raise RuntimeError(f"measured {row['envs']}, not the envs/ under {path}")
    return float(row["agent_steps_per_s"])


def run(
    seconds: float = 5.0,
    warmup: float = 1.0,
    *,
    batch: int = 1024,
    repeats: int = 3,
    torch_threads: int | None = None,
    progress: Callable[[str], None] = lambda m: None,
) -> dict[str, Any]:
    """The default scenario's speed under the three revisions, best of ``repeats``."""
    del torch_threads  # numpy only
    best: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-types-") as tmp:
        paths = {
            "before": export(BEFORE, Path(tmp) / "before"),
            "types": export(TYPES, Path(tmp) / "types"),
            "now": ROOT,
        }
        for k in range(repeats):
            for name, path in paths.items():
                progress(f"types cost: {name}, round {k + 1} of {repeats}")
                rate = measure(path, batch, seconds, warmup)
                best[name] = max(best.get(name, 0.0), rate)
    return {
        "machine": machine(),
        "config": {"batch": batch, "seconds": seconds, "repeats": repeats},
        "revisions": {"before": BEFORE, "types": TYPES, "now": "working tree"},
        "agent_steps_per_s": best,
        "types_vs_before": best["types"] / best["before"],
        "now_vs_before": best["now"] / best["before"],
        "target": TARGET,
    }


def format_report(report: dict[str, Any]) -> str:
    cfg, rates = report["config"], report["agent_steps_per_s"]
    lines = [
        f"The default 5 vs 5 scenario at {cfg['batch']} battles, best of {cfg['repeats']} "
        f"x {cfg['seconds']:g} s, one process per revision",
        "",
        "| envs/ at | agent-steps/s |",
        "|---|---:|",
    ]
    for name, rev in report["revisions"].items():
        lines.append(f"| {name} ({rev}) | {rates[name]:,.0f} |")
    verdict = "PASS" if report["types_vs_before"] >= report["target"] else "FAIL"
    lines += [
        "",
        f"types / before: {report['types_vs_before']:.3f}x  target >= {report['target']}  "
        f"{verdict}",
        f"now / before:   {report['now_vs_before']:.3f}x  (every rule added since, types among "
        "them)",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="timed budget per process (s)")
    ap.add_argument("--warmup", type=float, default=1.0, help="warm-up per process (s)")
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the report here")
    args = ap.parse_args(argv)
    report = run(
        args.seconds,
        args.warmup,
        batch=args.batch,
        repeats=args.repeats,
        progress=lambda m: print(m, file=sys.stderr, flush=True),
    )
    print(format_report(report))
    if args.json:
        write_json(report, Path(args.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
