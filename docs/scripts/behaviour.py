"""Print how teams fight greedy pursuit (or another rung): shots, hits, deaths, jammer use.

    .venv/bin/python docs/scripts/behaviour.py greedy tactical runs/x/checkpoints/ckpt-00006000.pt

Each argument is a ladder rung, a probe (below) or a checkpoint (its red team, on its run's
scenario); each plays red against ``--opponent`` on ``--battles`` battles and prints one
JSON line (``agents.behaviour``).

Probes are greedy's steering and thrust with a jammer rule, to measure what the jammer
decision alone is worth (``docs/agents.md``): ``greedy-jam-exposed`` jams whenever an enemy
within 350 m has its nose within 40 degrees of the UAV; ``greedy-jam-unless-shot`` does the
same unless the UAV has a target in its own attack zone (then it builds its lock).
``--jammer-off`` holds the jammer of every red policy off, so a learned team's steering and
thrust are measured without its jammer.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

from agents import checkpoint
from agents.behaviour import behaviour
from agents.run_config import RunConfig
from envs.config import ScenarioConfig
from envs.geometry import unit_heading
from envs.policy import Policy
from envs.scripted import LADDER, make_policy, team_view
from envs.state import BattleState
from services.jobs.policies import checkpoint_policy

EXPOSED_RANGE, EXPOSED_ANGLE = 350.0, 40.0  # the tactical rung's threat_range and jam_angle


def probe(rule: str) -> Policy:
    """Greedy with the jammer ``rule`` ("exposed" or "unless-shot") as a Policy."""
    greedy = make_policy("greedy")

    def policy(
        state: BattleState, cfg: ScenarioConfig, team: str, rng: np.random.Generator
    ) -> np.ndarray:
        act = greedy(state, cfg, team, rng)
        v = team_view(state, cfg, team)
        r = np.maximum(np.where(v.seen, v.dist, 1.0), 1e-9)
        cos_ac = np.sum(unit_heading(v.heading)[:, :, None] * v.rel, axis=-1) / r
        cos_de = np.sum(v.enemy_dir * v.rel, axis=-1) / r  # -1: its nose right on us
        exposed = v.seen & (v.dist <= EXPOSED_RANGE)
        exposed &= -cos_de >= math.cos(math.radians(EXPOSED_ANGLE))
        jam = exposed.any(axis=-1)
        if rule == "unless-shot":
            zone = v.seen & (v.dist <= cfg.attack_range) & (v.missiles[..., None] > 0)
            zone &= cos_ac >= math.cos(math.radians(cfg.attack_half_angle))
            jam &= ~zone.any(axis=-1)
        act[..., 2] = np.where(jam, 1.0, -1.0)
        return act

    return policy


PROBES = {"greedy-jam-exposed": "exposed", "greedy-jam-unless-shot": "unless-shot"}


def jammer_off(policy: Policy) -> Policy:
    """``policy`` with its jammer held off: what its steering and thrust win on their own."""

    def off(
        state: BattleState, cfg: ScenarioConfig, team: str, rng: np.random.Generator
    ) -> np.ndarray:
        act = np.array(policy(state, cfg, team, rng), copy=True)
        act[..., 2] = -1.0
        return act

    return off


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("red", nargs="+", help="a rung, a probe or a checkpoint")
    ap.add_argument("--opponent", choices=LADDER, default="greedy")
    ap.add_argument("--battles", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1001)
    ap.add_argument(
        "--jammer-off",
        action="store_true",
        help="hold every red policy's jammer off (what the steering and thrust win alone)",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    for name in args.red:
        red: Policy
        if name in LADDER:
            cfg, red = ScenarioConfig(), make_policy(name)
        elif name in PROBES:
            cfg, red = ScenarioConfig(), probe(PROBES[name])
        else:
            run = RunConfig.model_validate_json(checkpoint.load(Path(name))["run_config"])
            cfg = run.scenario
            red = checkpoint_policy(Path(name), "red", cfg)
        if args.jammer_off:
            red = jammer_off(red)
        report = behaviour(red, make_policy(args.opponent), cfg, args.battles, args.seed)
        tag = {"jammer": "off"} if args.jammer_off else {}
        print(json.dumps({"policy": name, **tag, "opponent": args.opponent, **report}))


if __name__ == "__main__":
    main()
