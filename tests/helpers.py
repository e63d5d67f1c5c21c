"""Hand-built battle states for tests, and the docs scripts as modules."""

from __future__ import annotations

import contextlib
import importlib
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import numpy as np

from envs import core
from envs.config import ScenarioConfig
from envs.state import BattleState


def deg(*a: float) -> np.ndarray:
    return np.radians(np.array(a, dtype=np.float64))


def one_battle(
    cfg: ScenarioConfig,
    xy: list[tuple[float, float]],
    heading_deg: list[float],
    **kw: object,
) -> BattleState:
    """A single battle with the given positions (metres) and compass headings (degrees)."""
    pos = np.array(xy, dtype=np.float64)[None]
    heading = deg(*heading_deg)[None]
    extra = {k: np.asarray(v)[None] for k, v in kw.items()}
    return core.build_state(cfg, pos, heading, **extra)


def straight(cfg: ScenarioConfig, state: BattleState, thrust: float = 0.0) -> np.ndarray:
    """Wings-level actions for everyone: no roll command, given thrust, jammers off."""
    a = np.zeros((state.n_battles, cfg.n_agents, 3))
    a[..., 1] = thrust
    a[..., 2] = -1.0
    return a


def many(state: BattleState, n: int) -> BattleState:
    """n copies of a one-battle state, each with its own random key."""
    s = BattleState.concat([state] * n)
    keys = np.arange(1, n + 1, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    return s.put(np.arange(n), BattleState(**{**s.__dict__, "key": keys}))


def far_apart(n: int, x0: float, spacing: float = 60.0) -> list[tuple[float, float]]:
    return [(x0, -spacing * (n - 1) / 2 + k * spacing) for k in range(n)]


def sqrt2() -> float:
    return math.sqrt(2.0)


@contextlib.contextmanager
def docs_script(name: str) -> Iterator[ModuleType]:
    """A script of docs/scripts imported as a module, for its tests."""
    scripts = str(Path(__file__).resolve().parents[1] / "docs" / "scripts")
    sys.path.insert(0, scripts)
    try:
        yield importlib.import_module(name)
    finally:
        sys.path.remove(scripts)
