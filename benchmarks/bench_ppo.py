"""One MAPPO update and one acting step per network: where the on-policy learner's time goes.

The ``mappo-vs-greedy`` preset's red learner on a real segment of its scenario (the preset's
``n_battles`` battles x ``segment_steps`` steps, 5 vs 5, random actions so every battle is
still going), one torch thread as a Ray learner actor has:

* ``update``: ``PPOLearner.learn`` on the segment (GAE, the return statistics, the preset's
  epochs x minibatches of actor and value steps, the input statistics), seconds per update and
  microseconds per battle-step;
* ``explore``: ``PPOLearner.explore`` on one step of every battle (the actor's sample and
  the value estimate a rollout worker makes each step), milliseconds per call;

for the MLP, the set encoder at the preset's ``slot_width`` 32 and at 16.  Beside them, the
set encoder's value at acting time with the global state pooled once per UAV (the
concatenated [state, observation] rows the update reads) and once per battle
(``ValueNet.team_values``, what ``explore`` does): the naive version measured in the same run.

A learner core that spends U microseconds per battle-step learns from at most 1e6 / U
environment steps per second, however fast the workers are: with one learner (the presets'
layout on two cores) a pipeline that learns from every step it makes is bound by that rate,
printed per network beside 8 times the paper-maddpg pipeline's measured rate
(``benchmarks/RESULTS.md``), issue 17's throughput bar.

    python -m benchmarks.bench_ppo [--seconds S] [--json PATH]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.ppo import PPOLearner, value_inputs
from agents.run_config import MAPPOTeam, RunConfig, preset
from agents.segments import Segment
from agents.teams import make_learner, team_spec
from benchmarks.bench_env import machine, write_json
from envs import core

NETWORKS: dict[str, dict[str, Any]] = {
    "mlp": {"network": "mlp"},
    "slots, width 32": {"network": "slots", "slot_width": 32},
    "slots, width 16": {"network": "slots", "slot_width": 16},
}
PAPER_MADDPG_STEPS_PER_S = 1_266.0  # benchmarks/RESULTS.md, 2026-12-21 (bench_onpolicy)


def segment(run: RunConfig, battles: int, seed: int = 0) -> tuple[Segment, np.ndarray]:
    """A segment of red's observations and global states from real battles (the behaviour
    columns drawn at random: their values do not change the work), and the last step's
    observations of every battle for acting."""
    cfg, steps = run.scenario, run.red.config.segment_steps  # type: ignore[union-attr]
    n, rng = cfg.n_red, np.random.default_rng(seed)
    s = core.reset(cfg, rng, battles)
    obs, states = [], []
    for _ in range(steps):
        actions = rng.uniform(-1, 1, (battles, cfg.n_red + cfg.n_blue, 3)).astype(np.float32)
        s, _ = core.step(s, actions, cfg)
        obs.append(core.observations(s, cfg)[:, :n])
        states.append(core.global_states(s, cfg))
    shape = (steps, battles, n)
    seg = Segment(
        team="red",
        version=0,
        obs=np.stack(obs).astype(np.float32),
        state=np.stack(states).astype(np.float32),
        raw=rng.normal(size=(*shape, 3)).astype(np.float32),
        log_prob=np.full(shape, -1.0, np.float32),
        value=rng.normal(size=shape).astype(np.float32),
        reward=rng.normal(size=shape).astype(np.float32),
        done=np.zeros(shape, bool),
        active=np.ones(shape, bool),
        last_value=np.zeros((battles, n), np.float32),
    )
    return seg, seg.obs[-1]


def timed(fn: Callable[[], Any], seconds: float, least: int = 2) -> float:
    """Seconds per call of ``fn``: at least ``least`` calls and ``seconds`` of them."""
    fn()  # warm-up: allocator, first-call paths
    calls, t0 = 0, time.perf_counter()
    while calls < least or time.perf_counter() - t0 < seconds:
        fn()
        calls += 1
    return (time.perf_counter() - t0) / calls


def run(
    seconds: float = 5.0,
    warmup: float = 0.0,
    *,
    battles: int | None = None,
    torch_threads: int | None = None,
    progress: Callable[[str], None] = lambda m: None,
) -> dict[str, Any]:
    """Every network's update and acting step; ``battles`` overrides the preset's."""
    del warmup  # each row warms up with one call
    threads = torch.get_num_threads()
    torch.set_num_threads(torch_threads or 1)
    try:
        return _measure(seconds, battles, progress)
    finally:
        torch.set_num_threads(threads)


def _measure(
    seconds: float, battles: int | None, progress: Callable[[str], None]
) -> dict[str, Any]:
    base = preset("mappo-vs-greedy")
    assert isinstance(base.red, MAPPOTeam)
    red = base.red.config
    battles = battles or base.n_battles
    seg, last_obs = segment(base, battles)
    state = seg.state[-1]
    rng = np.random.default_rng(1)
    spec = team_spec(base.scenario, "red")
    battle_steps = seg.steps * battles
    rows = []
    for name, fields in NETWORKS.items():
        progress(f"ppo update, {name}")
        config = red.model_copy(update=fields)
        learner = make_learner(config, spec, seed=0)
        assert isinstance(learner, PPOLearner)
        update_s = timed(lambda: learner.learn([seg]), seconds)  # noqa: B023 - called at once
        explore_s = timed(lambda: learner.explore(last_obs, state, rng), seconds / 2)  # noqa: B023
        rows.append(
            {
                "network": name,
                "update_s": update_s,
                "update_us_per_battle_step": 1e6 * update_s / battle_steps,
                "explore_ms": 1e3 * explore_s,
                "learner_bound_steps_per_s": battle_steps / update_s,
            }
        )
    progress("value at acting time, state per UAV against per battle")
    slots = make_learner(
        red.model_copy(update=NETWORKS["slots, width 32"]),
        spec,
        seed=0,
    )
    assert isinstance(slots, PPOLearner)
    obs = torch.as_tensor(last_obs.swapaxes(0, 1).copy())
    st = torch.as_tensor(state)
    with torch.no_grad():
        per_uav = timed(lambda: slots.critic.value(value_inputs(obs, st, "state")), seconds / 2)
        per_battle = timed(lambda: slots.critic.team_values(obs, st, "state"), seconds / 2)
    return {
        "machine": {**machine(), "torch_threads": torch.get_num_threads()},
        "config": {"battles": battles, "segment_steps": seg.steps, "seconds": seconds},
        "rows": rows,
        "value_state_per_uav_ms": 1e3 * per_uav,
        "value_state_per_battle_ms": 1e3 * per_battle,
        "value_per_uav_vs_per_battle": per_uav / per_battle,
        "target_steps_per_s": 8 * PAPER_MADDPG_STEPS_PER_S,
    }


def format_report(report: dict[str, Any]) -> str:
    cfg = report["config"]
    target = report["target_steps_per_s"]
    lines = [
        f"MAPPO (mappo-vs-greedy's red) on {cfg['battles']} battles x {cfg['segment_steps']} "
        f"steps, {report['machine']['torch_threads']} torch thread(s)",
        "",
        "| network | update (s) | us per battle-step | explore (ms) | learner-bound steps/s |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in report["rows"]:
        lines.append(
            f"| {r['network']} | {r['update_s']:.3f} | {r['update_us_per_battle_step']:.0f} | "
            f"{r['explore_ms']:.2f} | {r['learner_bound_steps_per_s']:,.0f} |"
        )
    mlp = report["rows"][0]["update_s"]
    lines.append("")
    for r in report["rows"][1:]:
        lines.append(f"{r['network']} / mlp: {r['update_s'] / mlp:.2f}x the update time")
    lines.append(
        f"value at acting time, state pooled per UAV / per battle: "
        f"{report['value_per_uav_vs_per_battle']:.2f}x "
        f"({report['value_state_per_uav_ms']:.2f} ms against "
        f"{report['value_state_per_battle_ms']:.2f} ms)"
    )
    lines.append(
        f"issue 17's bar, 8 x paper-maddpg ({PAPER_MADDPG_STEPS_PER_S:,.0f}/s): {target:,.0f} "
        "env steps/s; a network whose learner-bound rate is below it cannot reach it with one "
        "learner core"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="timed budget per row (s)")
    ap.add_argument("--battles", type=int, default=None, help="default: the preset's")
    ap.add_argument("--json", default=None, help="write the report here")
    args = ap.parse_args(argv)
    report = run(args.seconds, battles=args.battles, progress=lambda m: print(m, flush=True))
    print(format_report(report))
    if args.json:
        write_json(report, Path(args.json))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
