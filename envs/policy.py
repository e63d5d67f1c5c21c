"""What a team policy is to the simulator, and how two of them make the joint action.

A policy maps the batched state to its team's actions: ``policy(state, cfg, team, rng)``
returns (B, n_team, 3) for ``team`` in {"red", "blue"}.  Scripted opponents, replays, the CLI
and (later) trained or frozen teams all meet the core through this one signature.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from envs.config import ScenarioConfig
from envs.core import ACTION_DIM
from envs.state import BattleState

Policy = Callable[[BattleState, ScenarioConfig, str, np.random.Generator], np.ndarray]


def joint_actions(
    state: BattleState,
    cfg: ScenarioConfig,
    red_policy: Policy,
    blue_policy: Policy,
    rng: np.random.Generator,
) -> np.ndarray:
    """(B, A, 3) actions, red's first as the core expects, each team's shape checked."""
    b = state.n_battles
    parts = []
    for team, policy, n in (("red", red_policy, cfg.n_red), ("blue", blue_policy, cfg.n_blue)):
        act = np.asarray(policy(state, cfg, team, rng), dtype=np.float64)
        if act.shape != (b, n, ACTION_DIM):
            raise ValueError(
                f"the {team} policy must return actions of shape {(b, n, ACTION_DIM)} "
                f"(battles, {team} UAVs, 3), got {act.shape}"
            )
        parts.append(act)
    return np.concatenate(parts, axis=1)
