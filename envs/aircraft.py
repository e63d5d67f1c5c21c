"""The aircraft rules of every UAV of a scenario, per UAV: what its type (``UavType``) sets.

    ac = aircraft(cfg)          # built once per scenario by ``envs.core.tables``
    ac.v_max                    # a float where every UAV shares it, else (A,) per UAV

Each field is a float where all UAVs of the scenario share the value (every default
scenario, so the core's arithmetic there is exactly the single-type arithmetic) and an (A,)
array otherwise, which broadcasts against (B, A) arrays as is.  Against pairwise (B, A, A)
arrays, indexed [b, i, j], a value of the observer or shooter i is ``rows(x)`` and one of the
other UAV j is ``x`` itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from envs.config import TYPE_FIELDS, ScenarioConfig

PerUav = float | np.ndarray


def rows(x: PerUav) -> PerUav:
    """``x`` as the i (observer, shooter) axis of a pairwise (B, A, A) array."""
    return x[:, None] if isinstance(x, np.ndarray) else x


def pair_min(x: PerUav) -> PerUav:
    """(A, A) min(x_i, x_j) for a per-UAV ``x``, or ``x`` where everyone shares it."""
    return np.minimum(x[:, None], x[None, :]) if isinstance(x, np.ndarray) else x


@dataclass(frozen=True)
class Aircraft:
    """Per-UAV rules (float or (A,)); angles in radians, their cosines precomputed."""

    kind: np.ndarray  # (A,) int, index into ScenarioConfig.type_names
    mass: PerUav
    max_thrust: PerUav
    drag_coef: PerUav
    v_min: PerUav
    v_max: PerUav
    v_init: PerUav
    max_roll: PerUav  # radians
    max_roll_rate: PerUav  # radians per second
    radar_range: PerUav
    comm_range: PerUav
    jammer: PerUav  # 1.0 where the UAV carries a jammer
    jam_range: PerUav
    missiles: PerUav
    attack_range: PerUav
    cos_attack: PerUav  # cos of attack_half_angle
    vulnerable_range: PerUav
    cos_vulnerable: PerUav  # cos of vulnerable_half_angle
    p_hit: PerUav
    p_hit_tail: PerUav

    @property
    def every_jammer(self) -> bool:
        """Whether every UAV carries a jammer (no masking of the switch needed)."""
        return bool(np.all(np.asarray(self.jammer) > 0))

    def take(self, idx: slice | np.ndarray) -> Aircraft:
        """The rules of the UAVs at ``idx`` (a team), floats unchanged."""
        return Aircraft(
            **{
                f.name: v[idx] if isinstance(v := getattr(self, f.name), np.ndarray) else v
                for f in fields(self)
            }
        )


_CONVERT = {
    "max_roll": math.radians,
    "max_roll_rate": math.radians,
    "attack_half_angle": lambda d: math.cos(math.radians(d)),
    "vulnerable_half_angle": lambda d: math.cos(math.radians(d)),
}
_RENAME = {"attack_half_angle": "cos_attack", "vulnerable_half_angle": "cos_vulnerable"}


def aircraft(cfg: ScenarioConfig) -> Aircraft:
    """Every UAV's rules from its type."""
    names = cfg.type_names
    agent_types = cfg.agent_types
    rules = {n: cfg.type_rules(n) for n in names}
    values = {}
    for field in TYPE_FIELDS:
        convert = _CONVERT.get(field, float)
        per = np.array([convert(float(rules[t][field])) for t in agent_types])
        values[_RENAME.get(field, field)] = float(per[0]) if np.all(per == per[0]) else per
    kind = np.array([names.index(t) for t in agent_types], dtype=np.int64)
    return Aircraft(kind=kind, **values)
