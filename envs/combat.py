"""Attack and vulnerable zones, locking, missiles and hits (paper Fig. 1-2, section 3.1).

Staging: a target held in the shooter's attack zone (measured range <= d_ac, attack angle <=
theta_ac) for ``lock_steps`` consecutive steps is locked; the shooter then fires one missile at
its longest-held lock.  The missile is resolved in the same step (flight time is below dt):
it hits with ``p_hit_tail`` when the shooter sits in the target's vulnerable zone (range <= d_de,
defend angle <= theta_de) and ``p_hit`` otherwise, times ``jam_hit_factor`` when the shooter is
jammed; a missile fired at a target whose true range exceeds d_ac (a jammed fire control's
mistake) cannot reach it and misses.  A UAV with its jammer on cannot hold a lock (its
emitter is busy): its locks reset.
Leaving the arena or coming within ``collision_radius`` of any other UAV at any moment of the
step (straight-line motion between the step's end points) destroys a UAV.
"""

from __future__ import annotations

import numpy as np

from envs.aircraft import PerUav


def out_of_arena(pos: np.ndarray, alive: np.ndarray, half_size: float) -> np.ndarray:
    """Live UAVs (B, A) outside the square arena."""
    return alive & (np.abs(pos) > half_size).any(axis=-1)


def closest_approach(
    dx0: np.ndarray, dy0: np.ndarray, dx1: np.ndarray, dy1: np.ndarray
) -> np.ndarray:
    """Smallest distance (B, A, A) of each pair during a step, moving in straight lines.

    ``d*0`` are the pair offsets at the start of the step and ``d*1`` at its end.  Checking
    only the end points would let two UAVs closing at 80 m/s pass through each other.
    """
    ddx, ddy = dx1 - dx0, dy1 - dy0
    moved = ddx * ddx + ddy * ddy
    frac = -(dx0 * ddx + dy0 * ddy) / np.maximum(moved, 1e-12)
    frac = np.minimum(np.maximum(frac, 0.0), 1.0)
    cx, cy = dx0 + frac * ddx, dy0 + frac * ddy
    return np.sqrt(cx * cx + cy * cy)


def collided(min_dist: np.ndarray, alive: np.ndarray, radius: float) -> np.ndarray:
    """Live UAVs (B, A) that came within ``radius`` of another live UAV of either team."""
    n = min_dist.shape[-1]
    close = (min_dist < radius) & ~np.eye(n, dtype=bool)[None]
    return alive & (close & alive[:, None, :]).any(axis=-1)


def in_attack_zone(
    range_meas: np.ndarray, cos_ac: np.ndarray, attack_range: PerUav, cos_half_angle: PerUav
) -> np.ndarray:
    """(B, A, A): j inside i's attack cone as i's fire control sees it."""
    return (range_meas <= attack_range) & (cos_ac >= cos_half_angle)


def committed_on(
    dist: np.ndarray,
    cos_ac: np.ndarray,
    armed: np.ndarray,
    alive: np.ndarray,
    enemy: np.ndarray,
    attack_range: PerUav,
    cos_attack: PerUav,
    cos_nose: PerUav,
) -> np.ndarray:
    """(B, A, A): UAV j is *committed* on its enemy k (true geometry): j is ``armed`` (alive,
    missiles left), live k sits inside j's attack zone, and k's nose is off j (the cosine of
    k's attack angle on j below ``cos_nose``, per k).  Such a j is busy with k and no threat
    to whoever attacks it: the shot an ally of k takes at it is the 'bag' of drag and bag.
    ``attack_range`` and ``cos_attack`` are per j (the middle axis: ``rows``), ``cos_nose``
    per k (the last axis), ``enemy`` (A, A) the pairs of opposite teams."""
    zone = in_attack_zone(dist, cos_ac, attack_range, cos_attack)
    off = cos_ac.swapaxes(1, 2) < cos_nose  # [b, j, k]: k's attack angle on j
    return zone & off & enemy[None] & armed[:, :, None] & alive[:, None, :]  # type: ignore[no-any-return]


def shots_at_committed(committed: np.ndarray, fired: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(B, A): i fired at a target committed on one of i's allies (not on i itself)."""
    b = np.arange(fired.shape[0])[:, None]
    i = np.arange(fired.shape[1])[None, :]
    on_others = committed.sum(axis=2)[b, target] > committed[b, target, i]
    return fired & on_others  # type: ignore[no-any-return]


def in_vulnerable_zone(
    dist: np.ndarray, cos_de: np.ndarray, vulnerable_range: PerUav, cos_half_angle: PerUav
) -> np.ndarray:
    """(B, A, A): i inside j's vulnerable tail cone (true geometry)."""
    return (dist <= vulnerable_range) & (cos_de >= cos_half_angle)


def update_locks(lock: np.ndarray, tracking: np.ndarray) -> np.ndarray:
    """Lock counters (B, A, A): +1 while tracked, back to 0 the moment the track is lost."""
    return np.where(tracking, lock + 1, 0)


def choose_shots(
    lock: np.ndarray, cos_ac: np.ndarray, can_fire: np.ndarray, lock_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each shooter with a mature lock fires at the longest-held one (ties: nearest the nose).

    Returns ``fired`` (B, A) bool and ``target`` (B, A) int (meaningless where not fired).
    """
    mature = lock >= lock_steps
    score = np.where(mature, lock + 0.25 * (cos_ac + 1.0), -1.0)
    target = np.argmax(score, axis=-1)
    fired = can_fire & (np.max(score, axis=-1) >= 0.0)
    return fired, target


def resolve_shots(
    fired: np.ndarray, target: np.ndarray, p_hit: np.ndarray, roll: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Missile outcomes: ``hit`` (B, A) per shooter, ``killed`` (B, A) per target, and
    ``shot_at`` (B, A, A), the (shooter, target) pairs that fired this step.

    ``p_hit`` and the uniform ``roll`` are per shooter, already for its chosen target.
    """
    hit = fired & (roll < p_hit)
    n = fired.shape[-1]
    onehot = target[..., None] == np.arange(n)
    killed = (hit[..., None] & onehot).any(axis=1)
    return hit, killed, fired[..., None] & onehot
