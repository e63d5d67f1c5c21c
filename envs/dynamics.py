"""Roll-limited coordinated-turn kinematics (paper eq. 2-3), vectorised over (B, A).

Read as a coordinated turn at fixed height:
  roll'    = clip(roll + u_roll * max_roll_rate * dt, -max_roll, max_roll)
  speed'   = clip(v + (F / m - k v^2) * dt, v_min, v_max),  F = (u_thrust + 1) / 2 * F_max
  heading' = wrap(heading + g * tan(roll') / v' * dt)
  pos'     = pos + v' * (sin heading', cos heading') * dt
(semi-implicit Euler: each line uses the values just updated).  Positive roll turns right,
i.e. clockwise seen from above, which increases the compass heading.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from envs.aircraft import PerUav
from envs.geometry import wrap_angle

if TYPE_CHECKING:
    from envs.config import ScenarioConfig


def integrate(
    pos: np.ndarray,
    heading: np.ndarray,
    roll: np.ndarray,
    speed: np.ndarray,
    u_roll: np.ndarray,
    u_thrust: np.ndarray,
    moving: np.ndarray,
    *,
    dt: float,
    max_roll: PerUav,
    max_roll_rate: PerUav,
    mass: PerUav,
    max_thrust: PerUav,
    drag_coef: PerUav,
    v_min: PerUav,
    v_max: PerUav,
    gravity: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One step of eq. 2 for every UAV; rows where ``moving`` is False stay as they are.

    ``u_roll`` and ``u_thrust`` are commands in [-1, 1]; angles are radians.
    """
    # np.minimum/np.maximum rather than np.clip: the same result without np.clip's
    # Python-level overhead, which dominates on the one-battle adapter path.
    new_roll = np.maximum(np.minimum(roll + u_roll * (max_roll_rate * dt), max_roll), -max_roll)
    accel = (u_thrust + 1.0) * (0.5 * max_thrust / mass) - drag_coef * speed * speed
    new_speed = np.maximum(np.minimum(speed + accel * dt, v_max), v_min)
    new_heading = wrap_angle(heading + gravity * np.tan(new_roll) / new_speed * dt)
    if moving.all():  # the usual case: skip the masking
        ds = new_speed * dt
    else:
        new_roll = np.where(moving, new_roll, roll)
        new_speed = np.where(moving, new_speed, speed)
        new_heading = np.where(moving, new_heading, heading)
        ds = new_speed * dt * moving
    new_pos = np.empty_like(pos)
    new_pos[..., 0] = pos[..., 0] + ds * np.sin(new_heading)
    new_pos[..., 1] = pos[..., 1] + ds * np.cos(new_heading)
    return new_pos, new_heading, new_roll, new_speed


def roll_rate_command(
    desired_heading: np.ndarray,
    heading: np.ndarray,
    roll: np.ndarray,
    speed: np.ndarray,
    cfg: ScenarioConfig,
    max_roll: PerUav | np.ndarray | None = None,
    max_roll_rate: PerUav | np.ndarray | None = None,
    tau: float = 1.0,
) -> np.ndarray:
    """Roll-rate command in [-1, 1] that turns onto ``desired_heading`` (the shorter way)."""
    err = wrap_angle(desired_heading - heading)
    return roll_rate_for_error(err, roll, speed, cfg, max_roll, max_roll_rate, tau)


def roll_rate_for_error(
    err: np.ndarray,
    roll: np.ndarray,
    speed: np.ndarray,
    cfg: ScenarioConfig,
    max_roll: PerUav | np.ndarray | None = None,
    max_roll_rate: PerUav | np.ndarray | None = None,
    tau: float = 1.0,
) -> np.ndarray:
    """Roll-rate command in [-1, 1] that closes a heading error ``err`` (radians, positive
    to the right), whose sign says which way to turn.

    Outer loop: close the heading error in about ``tau`` seconds, i.e. a turn rate of
    error / tau, which a coordinated turn gets from roll atan(rate * v / g), capped at the
    roll limit.  Inner loop: reach that roll in one step if the roll-rate limit allows.
    ``max_roll`` and ``max_roll_rate`` (radians, per UAV of ``err``'s last axis where UAV
    types differ) default to the scenario's own.
    """
    if max_roll is None:
        max_roll = math.radians(cfg.max_roll)
    if max_roll_rate is None:
        max_roll_rate = math.radians(cfg.max_roll_rate)
    want = np.arctan(err / tau * speed / cfg.gravity)
    want = np.clip(want, -max_roll, max_roll)
    per_step = max_roll_rate * cfg.dt
    return np.clip((want - roll) / per_step, -1.0, 1.0)
