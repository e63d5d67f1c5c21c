"""Print how teams fight greedy pursuit (or another rung): shots, hits, deaths, jammer use.

    .venv/bin/python docs/scripts/behaviour.py greedy tactical runs/x/checkpoints/ckpt-00006000.pt

Each argument is a ladder rung or a checkpoint (its red team, on its run's scenario); each
plays red against ``--opponent`` on ``--battles`` battles and prints one JSON line
(``agents.behaviour``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from agents import checkpoint
from agents.behaviour import behaviour
from agents.run_config import RunConfig
from envs.config import ScenarioConfig
from envs.scripted import LADDER, make_policy
from services.policies import checkpoint_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("red", nargs="+", help="a rung (random, greedy, tactical) or a checkpoint")
    ap.add_argument("--opponent", choices=LADDER, default="greedy")
    ap.add_argument("--battles", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1001)
    args = ap.parse_args()
    torch.set_num_threads(1)
    for name in args.red:
        if name in LADDER:
            cfg, red = ScenarioConfig(), make_policy(name)
        else:
            run = RunConfig.model_validate_json(checkpoint.load(Path(name))["run_config"])
            cfg = run.scenario
            red = checkpoint_policy(Path(name), "red", cfg)
        report = behaviour(red, make_policy(args.opponent), cfg, args.battles, args.seed)
        print(json.dumps({"policy": name, "opponent": args.opponent, **report}))


if __name__ == "__main__":
    main()
