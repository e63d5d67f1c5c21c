"""Scripted opponents: a ladder of hand-written team policies, weakest first.

The ladder is the yardstick learned policies are measured against, so every rung only uses
what a team can know: its own UAVs' states, the team picture (``state.picture``), the true
bearing to the enemies in that picture, and the range each UAV *measures* to them
(``state.range_meas``, corrupted while the UAV is jammed) plus their headings (observations
carry them as relative headings).  Enemy speeds, missiles, locks and jammers are never read.

Rungs (``LADDER``, in increasing strength):

``random``
    Uniform actions in [-1, 1]^3 every step: a random roll rate, a random thrust and the
    jammer on about half the time.  It rarely holds a lock (the jammer resets it) and often
    flies out of the arena: the floor of the ladder.

``greedy``
    Pure pursuit of the nearest enemy in the team picture at full thrust, jammer always off.
    With nobody in the picture it heads for the arena centre (towards the enemy side).  It
    turns back from the boundary before it would cross it.

``tactical``
    Plays the zones.  Each UAV picks the enemy it is best placed against (small attack angle,
    on the enemy's tail, near, a lock already building) and flies lag pursuit: it steers for
    a point behind the target so that it slides into the target's vulnerable tail zone
    instead of overshooting, and points its nose at the target once inside attack range.
    When an enemy has it in its nose cone and it has no lock opportunity of its own it
    switches the jammer on (the enemy's shot loses most of its hit probability and the enemy
    locks late) and breaks across the threat's nose; it slows down in hard turns to out-turn
    faster enemies, keeps clear of the boundary and of its allies, and once out of missiles
    keeps jamming to shield its allies.

``make_policy(name, strength)`` blends a rung with random play: each UAV each step follows the
rung with probability ``strength`` and otherwise acts uniformly at random, so strength 0 is
``random`` and 1 the pure rung.  Everything is vectorised over (battles, team UAVs).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from envs.config import ScenarioConfig
from envs.geometry import wrap_angle
from envs.state import BattleState

LADDER = ("random", "greedy", "tactical")
TEAMS = ("red", "blue")

Rung = Callable[["TeamView", ScenarioConfig, np.random.Generator], np.ndarray]


@dataclass(frozen=True)
class TeamView:
    """One team's knowledge, team-relative: own UAVs on axis 1 (n), enemies on axis 2 (m)."""

    pos: np.ndarray  # (B, n, 2) own positions
    heading: np.ndarray  # (B, n)
    roll: np.ndarray  # (B, n)
    speed: np.ndarray  # (B, n)
    alive: np.ndarray  # (B, n)
    missiles: np.ndarray  # (B, n)
    lock: np.ndarray  # (B, n, m) own fire-control lock counters
    seen: np.ndarray  # (B, n, m) enemy in the team picture
    rel: np.ndarray  # (B, n, m, 2) enemy position relative to the UAV: true bearing, measured range
    dist: np.ndarray  # (B, n, m) measured range (inf where not seen)
    enemy_dir: np.ndarray  # (B, n, m, 2) unit heading of each seen enemy (0 where not seen)
    ally_rel: np.ndarray  # (B, n, n, 2) ally position relative to the UAV
    ally_live: np.ndarray  # (B, n, n) live ally other than the UAV itself


def team_view(state: BattleState, cfg: ScenarioConfig, team: str) -> TeamView:
    """Slice the batched state into what ``team`` knows."""
    n_red = cfg.n_red
    own, other = (slice(0, n_red), slice(n_red, None))
    if team == "blue":
        own, other = other, own
    pos, epos = state.pos[:, own], state.pos[:, other]
    seen = state.picture[:, own, other] & state.alive[:, own, None]
    true_rel = epos[:, None, :, :] - pos[:, :, None, :]
    true_dist = np.linalg.norm(true_rel, axis=-1)
    meas = state.range_meas[:, own, other]
    # Bearing is true, range is what the UAV measures (jamming corrupts it).
    rel = true_rel * (meas / np.maximum(true_dist, 1e-9))[..., None]
    eh = state.heading[:, other]
    enemy_dir = np.stack([np.sin(eh), np.cos(eh)], axis=-1)[:, None] * seen[..., None]
    alive = state.alive[:, own]
    n = alive.shape[1]
    ally_live = alive[:, None, :] & alive[:, :, None] & ~np.eye(n, dtype=bool)[None]
    return TeamView(
        pos=pos,
        heading=state.heading[:, own],
        roll=state.roll[:, own],
        speed=state.speed[:, own],
        alive=alive,
        missiles=state.missiles[:, own],
        lock=state.lock[:, own, other],
        seen=seen,
        rel=rel * seen[..., None],
        dist=np.where(seen, meas, np.inf),
        enemy_dir=enemy_dir,
        ally_rel=pos[:, None, :, :] - pos[:, :, None, :],
        ally_live=ally_live,
    )


# --- steering ---------------------------------------------------------------------------


def bearing(rel: np.ndarray) -> np.ndarray:
    """Compass bearing (from north, clockwise) of relative vectors (..., 2)."""
    return np.arctan2(rel[..., 0], rel[..., 1])


def roll_rate_command(
    desired_heading: np.ndarray,
    heading: np.ndarray,
    roll: np.ndarray,
    speed: np.ndarray,
    cfg: ScenarioConfig,
    tau: float = 1.0,
) -> np.ndarray:
    """Roll-rate command in [-1, 1] that turns onto ``desired_heading``.

    Outer loop: close the heading error in about ``tau`` seconds, i.e. a turn rate of
    error / tau, which a coordinated turn gets from roll atan(rate * v / g), capped at the
    roll limit.  Inner loop: reach that roll in one step if the roll-rate limit allows.
    """
    err = wrap_angle(desired_heading - heading)
    max_roll = math.radians(cfg.max_roll)
    want = np.arctan(err / tau * speed / cfg.gravity)
    want = np.clip(want, -max_roll, max_roll)
    per_step = math.radians(cfg.max_roll_rate) * cfg.dt
    return np.clip((want - roll) / per_step, -1.0, 1.0)


def turn_radius(speed: np.ndarray, cfg: ScenarioConfig) -> np.ndarray:
    """Radius of the tightest turn at ``speed`` (full roll)."""
    return speed**2 / (cfg.gravity * math.tan(math.radians(cfg.max_roll)))


def avoid_boundary(
    desired: np.ndarray,
    pos: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    cfg: ScenarioConfig,
    margin: float = 100.0,
) -> np.ndarray:
    """Override the desired heading with the bearing to the centre near the boundary.

    A UAV needs about one turn radius (plus the time to roll in) to turn away from a wall,
    so look that far ahead, and also turn back whenever it already is inside the margin.
    """
    half = cfg.arena_size / 2.0
    ahead = turn_radius(speed, cfg) + speed * 2.0 * cfg.dt + margin
    u = np.stack([np.sin(heading), np.cos(heading)], axis=-1)
    probe = pos + u * ahead[..., None]
    danger = (np.abs(probe) > half - margin).any(axis=-1)
    danger |= (np.abs(pos) > half - 2.0 * margin).any(axis=-1)
    return np.where(danger, bearing(-pos), desired)


# --- rungs ------------------------------------------------------------------------------


def random_actions(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Uniform actions (B, n, 3): the jammer (> 0) is on half the time."""
    return rng.uniform(-1.0, 1.0, size=(*shape, 3))


def _random(view: TeamView, cfg: ScenarioConfig, rng: np.random.Generator) -> np.ndarray:
    return random_actions(rng, view.alive.shape)


def _no_contact_heading(view: TeamView, cfg: ScenarioConfig) -> np.ndarray:
    """Heading with nobody in the picture: for the arena centre, the way to the enemy."""
    return bearing(-view.pos)


def _nearest(view: TeamView) -> tuple[np.ndarray, np.ndarray]:
    """Index (B, n) of the nearest seen enemy and whether there is one."""
    idx = np.argmin(view.dist, axis=-1)
    return idx, np.isfinite(np.min(view.dist, axis=-1))


def _gather(arr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """arr[b, i, idx[b, i], ...] for a (B, n, m, ...) array."""
    ix = idx.reshape(*idx.shape, 1, *([1] * (arr.ndim - 3)))
    return np.take_along_axis(arr, ix, axis=2)[:, :, 0]


def _greedy(view: TeamView, cfg: ScenarioConfig, rng: np.random.Generator) -> np.ndarray:
    idx, any_seen = _nearest(view)
    rel = _gather(view.rel, idx)
    desired = np.where(any_seen, bearing(rel), _no_contact_heading(view, cfg))
    desired = avoid_boundary(desired, view.pos, view.heading, view.speed, cfg)
    act = np.empty((*view.alive.shape, 3))
    act[..., 0] = roll_rate_command(desired, view.heading, view.roll, view.speed, cfg)
    act[..., 1] = 1.0
    act[..., 2] = -1.0
    return act


@dataclass(frozen=True)
class Tactics:
    """Knobs of the tactical rung (distances in metres, angles in degrees, times in s)."""

    threat_range: float = 450.0  # an enemy this close with its nose on us is a threat
    threat_angle: float = 40.0  # ... its attack angle on us below this
    lag: float = 150.0  # aim this far behind the target while closing
    w_tail: float = 1.0  # target score weight of being on its tail (cos defend angle)
    w_range: float = 1.0  # ... penalty per radar range of distance
    w_lock: float = 0.5  # ... bonus for a lock already building
    ally_gap: float = 60.0  # steer apart from allies closer than this
    slow_error: float = 60.0  # heading error above which we cut thrust to turn tighter
    follow_gap: float = 150.0  # behind a target closer than this, ease off not to overshoot


TACTICS = Tactics()
