"""The cross-play evaluation service: a set of policies, every pair, as Ray tasks.

    POST /crossplay {"policies": [
        {"name": "maddpg-s0", "group": "maddpg",
         "policy": {"kind": "checkpoint", "run_id": "...", "team": "red"}},
        {"name": "greedy", "group": "scripted", "policy": {"kind": "scripted", "name": "greedy"}},
        ...], "episodes": 100, "seeds": [0]}

Each pair (i < j) is one Ray task that plays i against j for ``episodes`` battles per seed on
each side with greedy actions (``agents.crossplay.play_pair``).  When every pair is in, the
result holds the payoff table (wins, draws, losses, win and loss rates with Wilson intervals,
mean reward difference with its interval), the ratings, the all-against-all meta-game
equilibrium, and the equilibrium between every two groups (populations) of policies.
"""

from __future__ import annotations

import itertools
import os
from collections import OrderedDict
from typing import Annotated, Any

from pydantic import Field, field_validator

from agents.crossplay import PairResult, PayoffTable, play_pair
from agents.metagame import population_game, rate
from envs.config import ScenarioConfig
from envs.validation import FrozenModel
from services.jobs.policies import PolicySpec, build_policy

NAME_PATTERN = r"^[A-Za-z0-9._:-]{1,64}$"


class NamedPolicy(FrozenModel):
    """One policy of a cross-play table, with its name and group."""

    name: str = Field(..., pattern=NAME_PATTERN, description="Unique name in the table")
    group: str = Field(
        "default",
        pattern=NAME_PATTERN,
        description="Population the policy belongs to (e.g. maddpg, masac, scripted)",
    )
    policy: PolicySpec = Field(..., description="A scripted rung or a run's checkpoint")


class CrossplayCreate(FrozenModel):
    """Every pair of ``policies`` for ``episodes`` battles per seed and side."""

    policies: list[NamedPolicy] = Field(
        ..., min_length=2, max_length=64, description="The policies (2 to 64)"
    )
    episodes: int = Field(100, ge=1, le=10_000, description="Battles per seed and side")
    seeds: list[Annotated[int, Field(ge=0, le=2**32 - 1)]] = Field(
        default_factory=lambda: [0], min_length=1, max_length=16, description="Evaluation seeds"
    )
    scenario: ScenarioConfig | None = Field(
        None, description="The battle; None: the checkpoints' scenario (or the default one)"
    )

    @field_validator("policies")
    @classmethod
    def _unique_names(cls, policies: list[NamedPolicy]) -> list[NamedPolicy]:
        names = [p.name for p in policies]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"policy names must be unique, repeated: {', '.join(twice)}")
        return policies


# Policies a worker process has built, most recently used last: a table plays each policy
# against every other, and Ray reuses a worker process for the pair tasks, so each policy is
# loaded once per process instead of once per pair (a 5v5 checkpoint is tens of MB).
POLICY_CACHE_SIZE = 32
_policies: OrderedDict[tuple[Any, ...], Any] = OrderedDict()


def cached_policy(spec_json: str, path: str | None, scenario_json: str) -> Any:
    """``build_policy`` once per (spec, checkpoint file as it is now, scenario) in a process."""
    stamp = None
    if path is not None:
        st = os.stat(path)
        stamp = (st.st_size, st.st_mtime_ns)
    key = (spec_json, path, stamp, scenario_json)
    if key in _policies:
        _policies.move_to_end(key)
        return _policies[key]
    scenario = ScenarioConfig.model_validate_json(scenario_json)
    policy = build_policy(NamedPolicy.model_validate_json(spec_json).policy, path, scenario)
    _policies[key] = policy
    while len(_policies) > POLICY_CACHE_SIZE:
        _policies.popitem(last=False)
    return policy


def pair_task(
    spec_a_json: str,
    path_a: str | None,
    spec_b_json: str,
    path_b: str | None,
    scenario_json: str,
    episodes: int,
    seeds: list[int],
) -> dict[str, Any]:
    """One pair of the table (runs as a Ray task): A's counts and reward-difference sums."""
    import torch

    torch.set_num_threads(1)
    scenario = ScenarioConfig.model_validate_json(scenario_json)
    a = cached_policy(spec_a_json, path_a, scenario_json)
    b = cached_policy(spec_b_json, path_b, scenario_json)
    r = play_pair(a, b, scenario, episodes, tuple(seeds))
    return {
        "wins": r.wins,
        "draws": r.draws,
        "losses": r.losses,
        "reward_diff_sum": r.reward_diff_sum,
        "reward_diff_sq": r.reward_diff_sq,
    }


def launch_pairs(
    policies: list[NamedPolicy],
    paths: list[str | None],
    scenario: ScenarioConfig,
    episodes: int,
    seeds: list[int],
    num_cpus: float,
    only: list[tuple[int, int]] | None = None,
) -> dict[tuple[int, int], Any]:
    """One Ray task per pair (i < j) of ``policies`` (or of ``only``); ``paths`` holds
    checkpoint files."""
    import ray

    task = ray.remote(pair_task).options(num_cpus=num_cpus)
    sj = scenario.model_dump_json()
    n = len(policies)
    return {
        (i, j): task.remote(
            policies[i].model_dump_json(),
            paths[i],
            policies[j].model_dump_json(),
            paths[j],
            sj,
            episodes,
            list(seeds),
        )
        for i, j in (only if only is not None else itertools.combinations(range(n), 2))
    }


def report(req: CrossplayCreate, pairs: dict[tuple[int, int], dict[str, Any]]) -> dict[str, Any]:
    """The finished table with its ratings and meta-game equilibria."""
    names = [p.name for p in req.policies]
    table = PayoffTable.from_pairs(names, {k: PairResult(**v) for k, v in pairs.items()})
    groups: dict[str, list[str]] = {}
    for p in req.policies:
        groups.setdefault(p.group, []).append(p.name)
    populations = []
    keys = sorted(groups)
    for i, g in enumerate(keys):
        for h in keys[i + 1 :]:
            eq = population_game(table, groups[g], groups[h])
            populations.append({"rows_group": g, "cols_group": h, **eq.as_dict()})
    return {
        "table": table.as_dict(),
        "groups": groups,
        "ratings": [r.as_dict() for r in rate(table)],
        "equilibrium": population_game(table).as_dict(),
        "populations": populations,
    }
