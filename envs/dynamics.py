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

import numpy as np

from envs.geometry import wrap_angle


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
    max_roll: float,
    max_roll_rate: float,
    mass: float,
    max_thrust: float,
    drag_coef: float,
    v_min: float,
    v_max: float,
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
