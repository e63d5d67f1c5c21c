"""Hand-built battle states for tests, the small run the pipeline tests share, and the docs
scripts as modules."""

from __future__ import annotations

import contextlib
import importlib
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from agents.config import MADDPGConfig, MASACConfig
from agents.run_config import MADDPGTeam, MASACTeam, RunConfig
from envs import core
from envs.config import ScenarioConfig
from envs.state import BattleState

# The small, quick run of the trainer, Ray-pipeline and control-plane tests: 2 vs 2 on
# 30-step battles, MASAC red against MADDPG blue with 16x16 networks, so that the
# plumbing, not the learning, takes the time.
SMALL_SCENARIO = ScenarioConfig(n_red=2, n_blue=2, max_steps=30)
SMALL_LEARNER: dict[str, Any] = dict(
    hidden=(16, 16), batch_size=64, update_every=32, warmup_steps=128
)
SMALL_DISTRIBUTED: dict[str, Any] = dict(
    workers=1, steps_per_call=10, worker_cpus=0.25, learner_cpus=0.25
)


def small_run(learner: dict[str, Any] | None = None, **changes: Any) -> RunConfig:
    """The small run (120 episodes of 8 battles, no checkpoints, seed 5) with ``changes`` to
    its fields; ``learner`` changes both learners' configs, ``distributed`` is merged into
    ``SMALL_DISTRIBUTED``."""
    nets = {**SMALL_LEARNER, **(learner or {})}
    base: dict[str, Any] = dict(
        scenario=SMALL_SCENARIO,
        red=MASACTeam(config=MASACConfig(**nets)),
        blue=MADDPGTeam(config=MADDPGConfig(**nets)),
        episodes=120,
        n_battles=8,
        replay={"capacity": 20_000},
        checkpoint_every=0,
        seed=5,
    )
    dist = {**SMALL_DISTRIBUTED, **changes.pop("distributed", {})}
    return RunConfig(**{**base, **changes, "distributed": dist})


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
