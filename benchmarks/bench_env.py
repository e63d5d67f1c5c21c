"""Environment throughput, measured side by side with peers in one process: agent-steps/s.

Each row runs for a fixed wall-clock budget after a warm-up, split into interleaved rounds
(every row once per round) so that the machine's drift hits the rows alike:

* ``core_b{B}``: the batched core (``envs.core.step``, autoreset, every rule and observation)
  over B battles, 5v5; B * A agent-steps per call.
* ``core_mixed_b1024``: the same over the mixed swarm of ``envs.config.mixed_5v5`` (3
  fighters, 1 EW aircraft, 1 scout a side): what UAV types cost where they are used (per-UAV
  rules broadcast, type columns in observations).  Without types the core keeps every rule a
  float (``envs.aircraft``), the single-type arithmetic, so the default rows pay nothing.
* ``adapter``: our PettingZoo ParallelEnv (one battle); one agent-step per acting agent.
* ``mpe``: PettingZoo MPE ``simple_tag`` (mpe2), 5 good + 5 adversaries, continuous actions.
* ``vmas``: VMAS ``simple_tag``, 5 good + 5 adversaries, 1024 envs on the CPU.
* ``adapter_sampled``, ``mpe_sampled``: the two ParallelEnvs in a user's loop, every live
  agent's action drawn with ``env.action_space(a).sample()`` each step.

Elsewhere random actions are drawn before timing into a small pool that the timed loop
cycles through.
Peers (``mpe2``, ``vmas``: the ``bench`` extra) are imported only when their row runs.

    python -m benchmarks.bench_env [--seconds S] [--warmup W] [--json PATH]
"""

from __future__ import annotations

import argparse
import datetime
import functools
import importlib
import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from envs import core
from envs.config import ScenarioConfig, mixed_5v5

POOL = 8  # pre-drawn random action sets the timed loop cycles through
HORIZON = 100  # episode length given to peers, as our default max_steps
TEAM = 5  # agents per side in every row
CORE_BATCHES = (1, 64, 1024)
VMAS_ENVS = 1024
MISSING_HINT = "install the benchmark peers with `make bench` (pip extra `bench`: mpe2, vmas)"

Stepper = Callable[[], int]  # one step; returns the agent-steps it did


class MissingPeer(Exception):
    """A peer package (the ``bench`` extra) is not installed."""


@dataclass(frozen=True)
class Ratio:
    name: str
    numerator: str  # row id
    denominator: str
    target: float | None  # None: a figure to read, not a bar (the verdict is "info")


RATIOS = (
    Ratio("core(B=1024) / MPE simple_tag", "core_b1024", "mpe", 100.0),
    # Issue 19 raised the first environment benchmark's 4x to 10x, with no rule lost.
    Ratio(f"core(B=1024) / VMAS simple_tag({VMAS_ENVS})", "core_b1024", "vmas", 10.0),
    Ratio("adapter / MPE ParallelEnv", "adapter", "mpe", 5.0),
    # Issue 19: as a user's loop runs it, every agent's action drawn from its space each step.
    Ratio("adapter / MPE, sampled actions", "adapter_sampled", "mpe_sampled", 5.0),
    # What flying three UAV types costs; issue 19's bar on what the types cost the default
    # scenario is benchmarks/bench_types_cost.py (the default before and after them).
    Ratio("core mixed 5v5 / core default 5v5 (B=1024)", "core_mixed_b1024", "core_b1024", None),
)


@dataclass
class Row:
    id: str
    label: str
    batch: int  # battles or envs stepped by one call
    agents: int  # agents per battle
    calls: int  # step calls in the timed window
    agent_steps: int
    seconds: float
    agent_steps_per_s: float
    config: dict[str, Any] = field(default_factory=dict)


def run_for(step: Stepper, seconds: float) -> tuple[int, int, float]:
    """Call ``step`` until ``seconds`` have passed: (calls, agent-steps, elapsed seconds)."""
    calls = agent_steps = 0
    start = time.perf_counter()
    deadline = start + seconds
    while True:
        agent_steps += step()
        calls += 1
        now = time.perf_counter()
        if now >= deadline:
            return calls, agent_steps, now - start


def peer(name: str) -> Any:
    """Import a peer package, or raise ``MissingPeer`` naming the ``bench`` extra."""
    try:
        importlib.import_module(name.partition(".")[0])  # the package itself must be there
        return importlib.import_module(name)
    except ImportError as err:
        raise MissingPeer(f"{name} is not installed: {MISSING_HINT}") from err


def core_stepper(batch: int, seed: int = 0, cfg: ScenarioConfig | None = None) -> Stepper:
    cfg = ScenarioConfig() if cfg is None else cfg
    rng = np.random.default_rng(seed)
    a = cfg.n_red + cfg.n_blue
    pool = rng.uniform(-1.0, 1.0, size=(POOL, batch, a, core.ACTION_DIM))
    state = core.reset(cfg, rng, batch)
    k = 0

    def step() -> int:
        nonlocal state, k
        state, _ = core.step(state, pool[k % POOL], cfg)
        k += 1
        return batch * a

    return step


def _action_pool(env: Any, agents: Sequence[str], rng: np.random.Generator) -> list[dict]:
    """POOL dicts agent -> action, uniform over each agent's Box."""
    pool: list[dict] = [{} for _ in range(POOL)]
    for name in agents:
        space = env.action_space(name)
        draws = rng.uniform(space.low, space.high, size=(POOL, *space.shape))
        for i in range(POOL):
            pool[i][name] = draws[i].astype(space.dtype)
    return pool


def parallel_stepper(env: Any, seed: int = 0, *, sampled: bool = False) -> Stepper:
    """Random actions to a PettingZoo ParallelEnv; resets when ``env.agents`` is empty.

    ``sampled``: each live agent's action drawn from its action space every step, as a
    user's loop does (``env.action_space(a).sample()``), instead of cycling a pre-drawn pool.
    """
    env.reset(seed=seed)
    if sampled:
        for k, name in enumerate(env.possible_agents):
            env.action_space(name).seed(seed + k)

        def sample() -> int:
            if not env.agents:
                env.reset()
            acting = {a: env.action_space(a).sample() for a in env.agents}
            env.step(acting)
            return len(acting)

        return sample
    pool = _action_pool(env, env.possible_agents, np.random.default_rng(seed))
    k = 0

    def step() -> int:
        nonlocal k
        if not env.agents:
            env.reset()
        actions = pool[k % POOL]
        acting = {a: actions[a] for a in env.agents}
        env.step(acting)
        k += 1
        return len(acting)

    return step


def core_row(batch: int) -> tuple[Stepper, dict[str, Any]]:
    return core_stepper(batch), {"scenario": "ScenarioConfig() 5v5", "autoreset": True}


def core_mixed_row(batch: int) -> tuple[Stepper, dict[str, Any]]:
    cfg = mixed_5v5()
    return core_stepper(batch, cfg=cfg), {
        "scenario": "mixed_5v5(): 3 fighter, 1 ew, 1 scout a side",
        "types": list(cfg.type_names),
        "autoreset": True,
    }


def adapter_stepper(sampled: bool = False) -> tuple[Stepper, dict[str, Any]]:
    from envs.uav_swarm import parallel_env

    stepper = parallel_stepper(parallel_env(), sampled=sampled)
    return stepper, {"scenario": "ScenarioConfig() 5v5", "actions": _actions(sampled)}


def mpe_stepper(sampled: bool = False) -> tuple[Stepper, dict[str, Any]]:
    simple_tag_v4 = peer("mpe2.simple_tag_v4")
    conf = {"num_good": TEAM, "num_adversaries": TEAM, "max_cycles": HORIZON}
    env = simple_tag_v4.parallel_env(continuous_actions=True, **conf)
    stepper = parallel_stepper(env, sampled=sampled)
    return stepper, {**conf, "num_obstacles": "default (2)", "actions": _actions(sampled)}


def _actions(sampled: bool) -> str:
    return "action_space(a).sample() every step" if sampled else f"a pre-drawn pool of {POOL}"


def vmas_stepper(
    num_envs: int = VMAS_ENVS, torch_threads: int | None = None, seed: int = 0, team: int = TEAM
) -> tuple[Stepper, dict[str, Any]]:
    """VMAS on the CPU with torch's own thread count unless ``torch_threads`` is given;
    ``team`` good agents against ``team`` adversaries."""
    vmas = peer("vmas")
    torch = peer("torch")
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)  # the last row, so nothing else sees it
    conf = {"num_good_agents": team, "num_adversaries": team, "max_steps": HORIZON}
    env = vmas.make_env(
        "simple_tag", num_envs=num_envs, device="cpu", continuous_actions=True, seed=seed, **conf
    )
    env.reset()
    pool = [env.get_random_actions() for _ in range(POOL)]
    agent_steps = num_envs * env.n_agents
    k = 0

    def step() -> int:
        nonlocal k
        _, _, dones, _ = env.step(pool[k % POOL])
        k += 1
        if dones.all():
            env.reset()
        elif dones.any():
            for i in torch.nonzero(dones).flatten().tolist():
                env.reset_at(i)
        return agent_steps

    extra = {"num_envs": num_envs, "device": "cpu", "torch_threads": torch.get_num_threads()}
    return step, {**conf, **extra}


@dataclass(frozen=True)
class Spec:
    id: str
    label: str
    batch: int
    make: Callable[[], tuple[Stepper, dict[str, Any]]]
    peer: bool = False
    agents: int = 2 * TEAM  # agents per battle or env


def specs(
    core_batches: Sequence[int] = CORE_BATCHES, torch_threads: int | None = None
) -> list[Spec]:
    vmas = functools.partial(vmas_stepper, VMAS_ENVS, torch_threads)
    sampled_adapter = functools.partial(adapter_stepper, True)
    sampled_mpe = functools.partial(mpe_stepper, True)
    rows = [
        Spec(f"core_b{b}", f"core B={b}", b, functools.partial(core_row, b)) for b in core_batches
    ]
    if 1024 in core_batches:
        mixed = functools.partial(core_mixed_row, 1024)
        rows.append(Spec("core_mixed_b1024", "core mixed 5v5 B=1024", 1024, mixed))
    return rows + [
        Spec("adapter", "adapter ParallelEnv", 1, adapter_stepper),
        Spec("mpe", "MPE simple_tag ParallelEnv", 1, mpe_stepper, peer=True),
        Spec("adapter_sampled", "adapter, sampled actions", 1, sampled_adapter),
        Spec("mpe_sampled", "MPE, sampled actions", 1, sampled_mpe, peer=True),
        Spec("vmas", f"VMAS simple_tag({VMAS_ENVS})", VMAS_ENVS, vmas, peer=True),
    ]


def measure_all(
    wanted: Sequence[Spec],
    seconds: float,
    warmup: float,
    progress: Callable[[str], None] | None = None,
    rounds: int = 1,
) -> tuple[list[Row], list[str]]:
    """Every row for ``seconds`` after its warm-up, in ``rounds`` interleaved rounds (each
    row ``seconds / rounds`` once per round, so that the machine's drift hits every row
    alike); a peer that is not installed is skipped and named."""
    made: list[tuple[Spec, Stepper, dict[str, Any]]] = []
    missing: list[str] = []
    for spec in wanted:
        try:
            step, config = spec.make()
        except MissingPeer as err:
            if str(err) not in missing:  # one line per package, not per row of it
                missing.append(str(err))
            continue
        run_for(step, warmup)
        made.append((spec, step, config))
    totals = {spec.id: [0, 0, 0.0] for spec, _, _ in made}
    for _ in range(rounds):
        for spec, step, _ in made:
            for k, v in enumerate(run_for(step, seconds / rounds)):
                totals[spec.id][k] += v
    rows: list[Row] = []
    for spec, _, config in made:
        calls, agent_steps, elapsed = totals[spec.id]
        row = Row(
            id=spec.id,
            label=spec.label,
            batch=spec.batch,
            agents=spec.agents,
            calls=int(calls),
            agent_steps=int(agent_steps),
            seconds=elapsed,
            agent_steps_per_s=agent_steps / elapsed,
            config=config,
        )
        rows.append(row)
        if progress is not None:
            progress(f"{row.label}: {row.agent_steps_per_s:,.0f} agent-steps/s")
    return rows, missing


def tune_allocator() -> dict[str, Any]:
    """Call ``envs.perf.tune_allocator()`` if that function exists; say whether it ran."""
    try:
        perf = importlib.import_module("envs.perf")
    except ModuleNotFoundError:
        perf = None
    fn = getattr(perf, "tune_allocator", None)
    if fn is None:
        return {"used": False}
    result = fn()
    plain = result is None or isinstance(result, bool | int | float | str)
    return {"used": True, "result": result if plain else repr(result)}


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine() -> dict[str, Any]:
    cpu = None
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        models = [ln for ln in cpuinfo.read_text().splitlines() if ln.startswith("model name")]
        cpu = models[0].split(":", 1)[1].strip() if models else None
    return {
        "nproc": os.cpu_count(),
        "cpu_model": cpu,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        **{pkg: _version(pkg) for pkg in ("torch", "pettingzoo", "mpe2", "vmas")},
    }


def ratios(rows: Sequence[Row], wanted: Sequence[Ratio] = RATIOS) -> list[dict[str, Any]]:
    rate = {r.id: r.agent_steps_per_s for r in rows}
    out = []
    for q in wanted:
        value = None
        if q.numerator in rate and q.denominator in rate:
            value = rate[q.numerator] / rate[q.denominator]
        if value is None:
            verdict = "n/a"
        elif q.target is None:
            verdict = "info"
        else:
            verdict = "PASS" if value >= q.target else "FAIL"
        out.append({**asdict(q), "value": value, "verdict": verdict})
    return out


def run(
    seconds: float = 5.0,
    warmup: float = 1.0,
    *,
    core_batches: Sequence[int] = CORE_BATCHES,
    peers: bool = True,
    torch_threads: int | None = None,
    progress: Callable[[str], None] | None = None,
    rounds: int = 3,
) -> dict[str, Any]:
    """Measure every row, ``rounds`` interleaved rounds; the report is plain JSON-ready data."""
    allocator = tune_allocator()
    wanted = [s for s in specs(core_batches, torch_threads) if peers or not s.peer]
    rows, missing = measure_all(wanted, seconds, warmup, progress, rounds)
    return {
        "benchmark": "env",
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": machine(),
        "seconds": seconds,
        "warmup": warmup,
        "rounds": rounds,
        "tune_allocator": allocator,
        "rows": [asdict(r) for r in rows],
        "ratios": ratios(rows),
        "missing": missing,
    }


def format_report(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        f"env throughput, {report['date']}, {m['nproc']} x {m['cpu_model']}, "
        f"{report['seconds']:g} s per row in {report['rounds']} rounds after "
        f"{report['warmup']:g} s warm-up, "
        f"tune_allocator: {_allocator_note(report['tune_allocator'])}",
        "",
        f"| {'benchmark':<28} | {'batch':>5} | {'agents':>6} | {'steps':>7} "
        f"| {'agent-steps/s':>14} |",
        f"|{'-' * 30}|{'-' * 6}:|{'-' * 7}:|{'-' * 8}:|{'-' * 15}:|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['label']:<28} | {r['batch']:>5} | {r['agents']:>6} | {r['calls']:>7} "
            f"| {r['agent_steps_per_s']:>14,.0f} |"
        )
    lines.append("")
    for q in report["ratios"]:
        value = "n/a" if q["value"] is None else f"{q['value']:,.1f}x"
        bar = "no target" if q["target"] is None else f"target >= {q['target']:g}x"
        lines.append(f"{q['name']:<40} {value:>10}  {bar}  {q['verdict']}")
    lines += [f"skipped: {msg}" for msg in report["missing"]]
    return "\n".join(lines)


def _allocator_note(allocator: dict[str, Any]) -> str:
    if not allocator["used"]:
        return "not available"
    return f"used, returned {allocator['result']!r}"


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="timed budget per row (s)")
    ap.add_argument("--warmup", type=float, default=1.0, help="warm-up per row (s)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the rows")
    ap.add_argument("--json", type=Path, default=None, help="also write the report here")
    add_torch_threads(ap)
    return ap.parse_args(argv)


def add_torch_threads(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--torch-threads",
        type=int,
        default=None,
        help="torch threads for VMAS (default: torch's own; our numpy core runs on one core)",
    )


def write_json(report: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    report = run(
        args.seconds,
        args.warmup,
        torch_threads=args.torch_threads,
        progress=lambda msg: print(msg, flush=True),
        rounds=args.rounds,
    )
    print(format_report(report))
    if args.json is not None:
        write_json(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
