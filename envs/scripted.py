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
    With nobody in the picture it heads for the arena centre, where the teams meet, and
    circles it.  It turns back from the boundary before it would cross it.

``tactical``
    Plays the zones.  Each UAV picks the enemy it is best placed against (small attack angle,
    on the enemy's tail, near, a lock already building) and flies lag pursuit: it steers for
    a point behind the target so that it slides into the target's vulnerable tail zone
    instead of overshooting, and points its nose at the target once inside attack range.
    When an enemy has it in its nose cone and it has no clean shot of its own, it switches
    the jammer on (the enemy's shot then hits a third as often, and locks late) and, with
    the enemy's nose right on it, turns away.  A head-on shot is taken when the target sits
    in the jamming bubble of an ally, and otherwise declined: an even trade is worse than
    jamming.  It cuts thrust in hard turns (a slower UAV turns tighter), eases off behind a
    near target, steers clear of predicted collisions with allies and enemies and of the
    boundary, and once out of missiles jams near the enemy to shield its allies and keeps
    out of enemy noses (survivors decide a battle at the time limit).

With UAV types (``ScenarioConfig.uav_types``) every rung flies each UAV by its own type's
rules: its turn limits, radar, attack zone and jammer range.  A type that carries no
missiles (a scout) is never sent to pursue: under ``greedy`` and ``tactical`` it stands off
the enemy it would have chased, at three quarters of its radar range (out of enemy attack
zones, still feeding the team picture), and jams enemies inside its jamming range if it
carries a jammer.  A type without a jammer never switches one on.

``make_policy(name, strength)`` blends a rung with random play: each UAV each step follows the
rung with probability ``strength`` and otherwise acts uniformly at random, so strength 0 is
``random`` and 1 the pure rung.  Everything is vectorised over (battles, team UAVs).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from envs.aircraft import Aircraft, rows
from envs.config import ScenarioConfig
from envs.core import tables
from envs.dynamics import roll_rate_command
from envs.geometry import dot2, norm2, unit_heading, wrap_angle
from envs.policy import joint_actions
from envs.state import BattleState

__all__ = [
    "LADDER",
    "TACTICS",
    "ScriptedPolicy",
    "Tactics",
    "TeamView",
    "act_in_groups",
    "avoid_boundary",
    "bearing",
    "joint_actions",
    "make_policy",
    "random_actions",
    "roll_rate_command",
    "steer",
    "team_view",
    "turn_radius",
]

LADDER = ("random", "greedy", "tactical")
TEAMS = ("red", "blue")

Rung = Callable[["TeamView", ScenarioConfig, np.random.Generator, "Tactics"], np.ndarray]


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
    ally_live: np.ndarray  # (B, n, n) live ally in the UAV's comm component, not itself
    ac: Aircraft  # the own UAVs' rules (float, or (n,) where their types differ)
    enemy_ac: Aircraft  # the enemies' rules (their types are visible), (m,) or float

    def part(self, battles: slice) -> TeamView:
        """The view of the battles in ``battles`` (a slice: views of these arrays, no copy)."""
        arrays = (f.name for f in dataclasses.fields(self) if f.name not in ("ac", "enemy_ac"))
        return dataclasses.replace(self, **{k: getattr(self, k)[battles] for k in arrays})


def team_view(
    state: BattleState, cfg: ScenarioConfig, team: str, battles: np.ndarray | None = None
) -> TeamView:
    """Slice the batched state into what ``team`` knows, in the battles at ``battles``
    (indices; all of them when None): the view of ``state.take(battles)`` without copying
    the fields no view reads."""
    n_red = cfg.n_red
    own, other = (slice(0, n_red), slice(n_red, cfg.n_agents))
    if team == "blue":
        own, other = other, own
    b = slice(None) if battles is None else battles
    pos, epos = state.pos[b, own], state.pos[b, other]
    alive = state.alive[b, own]
    seen = state.picture[b, own, other] & alive[:, :, None]
    true_rel = epos[:, None, :, :] - pos[:, :, None, :]
    true_dist = norm2(true_rel)
    meas = state.range_meas[b, own, other]
    # Bearing is true, range is what the UAV measures (jamming corrupts it).
    rel = true_rel * (meas / np.maximum(true_dist, 1e-9))[..., None]
    enemy_dir = unit_heading(state.heading[b, other])[:, None] * seen[..., None]
    n = alive.shape[1]
    # Allies are known through the communication network, as in the observations.
    ally_live = state.reach[b, own, own] & alive[:, None, :] & ~np.eye(n, dtype=bool)[None]
    return TeamView(
        pos=pos,
        heading=state.heading[b, own],
        roll=state.roll[b, own],
        speed=state.speed[b, own],
        alive=alive,
        missiles=state.missiles[b, own],
        lock=state.lock[b, own, other],
        seen=seen,
        rel=rel * seen[..., None],
        dist=np.where(seen, meas, np.inf),
        enemy_dir=enemy_dir,
        ally_rel=pos[:, None, :, :] - pos[:, :, None, :],
        ally_live=ally_live,
        ac=tables(cfg).ac.take(own),
        enemy_ac=tables(cfg).ac.take(other),
    )


# --- steering ---------------------------------------------------------------------------


def bearing(rel: np.ndarray) -> np.ndarray:
    """Compass bearing (from north, clockwise) of relative vectors (..., 2)."""
    return np.arctan2(rel[..., 0], rel[..., 1])


def steer(desired_heading: np.ndarray, view: TeamView, cfg: ScenarioConfig) -> np.ndarray:
    """The turn action onto ``desired_heading`` in the scenario's ``action_mode``: a roll-rate
    command, or for the heading autopilot the offset off the nose (wrapped, over 180 deg)."""
    if cfg.action_mode == "heading":
        return wrap_angle(desired_heading - view.heading) / math.pi
    return roll_rate_command(
        desired_heading,
        view.heading,
        view.roll,
        view.speed,
        cfg,
        view.ac.max_roll,
        view.ac.max_roll_rate,
    )


def turn_radius(
    speed: np.ndarray, cfg: ScenarioConfig, max_roll: float | np.ndarray | None = None
) -> np.ndarray:
    """Radius of the tightest turn at ``speed`` (full roll; ``max_roll`` in radians, per
    UAV where types differ, the scenario's by default)."""
    roll = math.radians(cfg.max_roll) if max_roll is None else max_roll
    return speed**2 / (cfg.gravity * np.tan(roll))


def avoid_boundary(
    desired: np.ndarray,
    pos: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    cfg: ScenarioConfig,
    margin: float = 100.0,
    max_roll: float | np.ndarray | None = None,
) -> np.ndarray:
    """Override the desired heading with the bearing to the centre near the boundary.

    A UAV needs about one turn radius (plus the time to roll in) to turn away from a wall,
    so look that far ahead, and also turn back whenever it already is inside the margin.
    """
    half = cfg.arena_size / 2.0
    ahead = turn_radius(speed, cfg, max_roll) + speed * 2.0 * cfg.dt + margin
    probe = pos + unit_heading(heading) * ahead[..., None]
    danger = (np.abs(probe) > half - margin).any(axis=-1)
    danger |= (np.abs(pos) > half - 2.0 * margin).any(axis=-1)
    return np.where(danger, bearing(-pos), desired)


# --- rungs ------------------------------------------------------------------------------


def random_actions(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Uniform actions (B, n, 3): the jammer (> 0) is on half the time."""
    return rng.uniform(-1.0, 1.0, size=(*shape, 3))


def _no_contact_heading(view: TeamView, cfg: ScenarioConfig) -> np.ndarray:
    """Heading with nobody in the picture: for the arena centre, where the teams meet, then
    round it (flying *at* the centre point itself would make the bearing to it spin)."""
    to_centre = bearing(-view.pos)
    near = norm2(view.pos) < cfg.arena_size / 15.0
    return np.where(near, to_centre + 0.5 * np.pi, to_centre)


def _nearest(view: TeamView) -> tuple[np.ndarray, np.ndarray]:
    """Index (B, n) of the nearest seen enemy and whether there is one."""
    idx = np.argmin(view.dist, axis=-1)
    return idx, np.isfinite(np.min(view.dist, axis=-1))


def _gather(arr: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """arr[b, i, idx[b, i], ...] for a (B, n, m, ...) array."""
    b, n = idx.shape
    return arr[np.arange(b)[:, None], np.arange(n)[None, :], idx]  # type: ignore[no-any-return]


def _greedy(
    view: TeamView, cfg: ScenarioConfig, rng: np.random.Generator, tac: Tactics
) -> np.ndarray:
    """Nose on the nearest enemy at full thrust, never jamming (jamming would reset locks)."""
    idx, any_seen = _nearest(view)
    rel = _gather(view.rel, idx)
    desired = np.where(any_seen, bearing(rel), _no_contact_heading(view, cfg))
    desired, jam = _unarmed_types(desired, view, idx, any_seen)
    desired = avoid_boundary(
        desired, view.pos, view.heading, view.speed, cfg, 100.0, view.ac.max_roll
    )
    act = np.empty((*view.alive.shape, 3))
    act[..., 0] = steer(desired, view, cfg)
    act[..., 1] = 1.0
    act[..., 2] = np.where(jam, 1.0, -1.0)
    return act


def _standoff_heading(view: TeamView, idx: np.ndarray) -> np.ndarray:
    """Hold the enemy ``idx`` at three quarters of the UAV's radar range: straight at it
    beyond, turning through the beam to straight away as it comes to half that range (on
    the side the UAV already faces)."""
    standoff = 0.75 * np.asarray(view.ac.radar_range)
    dist = _gather(view.dist, idx)
    los = bearing(_gather(view.rel, idx))
    off = np.pi * np.clip((standoff - dist) / (0.5 * standoff), 0.0, 1.0)
    left, right = los - off, los + off
    go_left = np.abs(wrap_angle(left - view.heading)) < np.abs(wrap_angle(right - view.heading))
    return np.where(go_left, left, right)


def _unarmed_types(
    desired: np.ndarray, view: TeamView, idx: np.ndarray, has_target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """UAVs of a type without missiles stand off the enemy ``idx`` instead of chasing it and
    jam enemies inside their jamming range (if they carry a jammer): the heading (B, n) and
    jammer switch (B, n).  Every UAV of the default scenarios carries missiles."""
    unarmed = np.asarray(view.ac.missiles) == 0
    if not unarmed.any():
        return desired, np.zeros(view.alive.shape, dtype=bool)
    scout = unarmed & has_target
    desired = np.where(scout, _standoff_heading(view, idx), desired)
    near = (view.dist <= rows(view.ac.jam_range)).any(axis=-1)
    return desired, unarmed & near & (np.asarray(view.ac.jammer) > 0)


@dataclass(frozen=True)
class Tactics:
    """Knobs of the tactical rung (metres, degrees, seconds), tuned against ``greedy``."""

    threat_range: float = 350.0  # an enemy this near with its nose on us is dangerous
    jam_angle: float = 40.0  # ... its attack angle on us below this: jam (no clean shot)
    evade_angle: float = 20.0  # ... below this: also turn away
    evade_offset: float = 135.0  # turn away to this far off the threat's bearing
    lag: float = 75.0  # aim this far behind the target while closing
    w_tail: float = 1.0  # target score weight of sitting on its tail (cos defend angle)
    w_range: float = 1.0  # ... penalty per radar range of distance
    w_lock: float = 0.5  # ... bonus for a lock already building
    miss_gap: float = 40.0  # steer apart from UAVs predicted to pass closer than this
    miss_time: float = 3.0  # ... within this many seconds
    slow_error: float = 30.0  # heading error above which we cut thrust to turn tighter
    follow_gap: float = 150.0  # behind a target nearer than this, ease off not to overshoot


TACTICS = Tactics()


class Assessment(NamedTuple):
    """How each UAV (B, n) stands against each seen enemy (B, n, m)."""

    cos_ac: np.ndarray  # (B, n, m) cos of our attack angle on the enemy
    cos_de: np.ndarray  # (B, n, m) cos of its defend angle: 1 = we sit on its tail
    threat: np.ndarray  # (B, n, m) its nose is right on us: turn away
    jam: np.ndarray  # (B, n) switch the jammer on
    evade: np.ndarray  # (B, n) turn away from the worst threat


def _pair_cosines(view: TeamView) -> tuple[np.ndarray, np.ndarray]:
    """(B, n, m) cos of our attack angle on each seen enemy, and cos of its defend angle
    against us (1 = we sit dead astern of it; -1 = its nose points straight at us)."""
    r = np.maximum(np.where(view.seen, view.dist, 1.0), 1e-9)
    cos_ac = dot2(unit_heading(view.heading)[:, :, None, :], view.rel) / r
    cos_de = dot2(view.enemy_dir, view.rel) / r
    return cos_ac, cos_de


def _assess(view: TeamView, cfg: ScenarioConfig, tac: Tactics) -> Assessment:
    """Who has a shot, who is exposed to one, and so who jams and who turns away."""
    cos_ac, cos_de = _pair_cosines(view)
    armed = view.missiles > 0
    jam_range = rows(view.ac.jam_range)
    in_zone = view.seen & (cos_ac >= rows(view.ac.cos_attack))
    in_zone &= (view.dist <= rows(view.ac.attack_range)) & armed[..., None]
    nose = view.seen & (view.dist <= tac.threat_range)
    exposed = nose & (-cos_de >= math.cos(math.radians(tac.jam_angle)))
    threat = nose & (-cos_de >= math.cos(math.radians(tac.evade_angle)))
    # A clean shot: in our zone and not in the target's nose, or our lock about to mature
    # (a head-on trade at equal odds is a bad deal while jamming cuts its odds to a third).
    clean = in_zone & (~exposed | (view.lock >= cfg.lock_steps - 1))
    unarmed_jam = ~armed & (view.dist <= 1.5 * jam_range).any(axis=-1)
    # Allies with no shot at all surely jam: a head-on target inside one of their
    # bubbles shoots back at a third of the odds, so that shot is worth taking.
    covers = (exposed.any(axis=-1) & ~in_zone.any(axis=-1)) | unarmed_jam
    clean |= in_zone & _covered(view, covers, cfg)
    no_shot = ~clean.any(axis=-1)
    jam = (exposed.any(axis=-1) & no_shot) | unarmed_jam
    if not isinstance(view.ac.jammer, float):  # a type without a jammer cannot jam
        jam &= view.ac.jammer > 0
    # Out of missiles there is nothing left to fight for but survival: any nose is a threat.
    threat |= ~armed[..., None] & exposed
    evade = threat.any(axis=-1) & (no_shot | ~armed)
    return Assessment(cos_ac, cos_de, threat, jam, evade)


def _covered(view: TeamView, covers: np.ndarray, cfg: ScenarioConfig) -> np.ndarray:
    """(B, n, m): enemy j sits inside the jamming bubble of a covering ally of i."""
    covers = covers & (np.asarray(view.ac.jammer) > 0)
    bubble = covers[..., None] & (view.dist <= rows(view.ac.jam_range))  # (B, k, m)
    mates = view.ally_live.astype(np.float64)  # (B, i, k)
    return np.einsum("bik,bkm->bim", mates, bubble.astype(np.float64)) > 0


def _choose_target(
    view: TeamView, ev: Assessment, cfg: ScenarioConfig, tac: Tactics
) -> tuple[np.ndarray, np.ndarray]:
    """The seen enemy each UAV is best placed against (B, n), and whether there is one."""
    score = (
        ev.cos_ac
        + tac.w_tail * ev.cos_de
        - tac.w_range * view.dist / rows(view.ac.radar_range)
        + tac.w_lock * (view.lock > 0)  # stick with a lock in progress
    )
    score = np.where(view.seen, score, -np.inf)
    return np.argmax(score, axis=-1), np.isfinite(np.max(score, axis=-1))


def _attack_heading(
    view: TeamView, idx: np.ndarray, cfg: ScenarioConfig, tac: Tactics
) -> np.ndarray:
    """Lag pursuit: aim behind the target while closing (pure pursuit from afar overshoots
    a turning target and ends in a head-on pass), straight at it inside attack range."""
    rel = _gather(view.rel, idx)
    dist = _gather(view.dist, idx)
    lag = np.where(dist > view.ac.attack_range, tac.lag, 0.0)
    return bearing(rel - _gather(view.enemy_dir, idx) * lag[..., None])


def _evade_heading(view: TeamView, ev: Assessment, tac: Tactics) -> np.ndarray:
    """Turn away from the worst threat, to ``evade_offset`` off its bearing on the side we
    already face (the shorter turn).  Opening the range beats beaming it (90 degrees) in
    duels: a jammed enemy's lock needs its noisy range reading under the attack range for
    ``lock_steps`` steps in a row, which gets unlikely fast as the true range grows."""
    worst = np.where(ev.threat, -ev.cos_de - view.dist / tac.threat_range, -np.inf)
    los = bearing(_gather(view.rel, np.argmax(worst, axis=-1)))
    off = math.radians(tac.evade_offset)
    left, right = los - off, los + off
    go_left = np.abs(wrap_angle(left - view.heading)) < np.abs(wrap_angle(right - view.heading))
    return np.where(go_left, left, right)


def _avoid_collisions(
    desired: np.ndarray, view: TeamView, cfg: ScenarioConfig, tac: Tactics
) -> np.ndarray:
    """Turn away from the nearest predicted miss, ally or enemy (a collision kills both).

    Closest approach in straight flight within ``miss_time``: allies' velocities are
    known, an enemy's speed is taken as v_max (the worst case) along its heading.
    """
    vel = unit_heading(view.heading) * view.speed[..., None]  # (B, n, 2)
    rel = np.concatenate([view.ally_rel, view.rel], axis=2)  # (B, n, n + m, 2)
    v_other = np.concatenate(
        [
            np.broadcast_to(vel[:, None], view.ally_rel.shape),
            view.enemy_dir * rows(view.enemy_ac.v_max),
        ],
        axis=2,
    )
    rv = v_other - vel[:, :, None, :]
    t = -dot2(rel, rv) / np.maximum(dot2(rv, rv), 1e-9)
    miss = rel + rv * np.clip(t, 0.0, tac.miss_time)[..., None]
    live = np.concatenate([view.ally_live, view.seen], axis=2)
    gap = np.where(live, norm2(miss), np.inf)
    away = bearing(-_gather(miss, np.argmin(gap, axis=-1)))
    return np.where(np.min(gap, axis=-1) < tac.miss_gap, away, desired)


def _thrust(
    view: TeamView, desired: np.ndarray, idx: np.ndarray, ev: Assessment, tac: Tactics
) -> np.ndarray:
    """Full thrust to close, ease off behind a near target so as not to overshoot it, and
    cut thrust in hard turns: the turn radius grows with the square of the speed."""
    dist = _gather(view.dist, idx)  # inf without a target: full thrust
    behind = _gather(ev.cos_de, idx) > 0.5
    thrust = np.where(behind, np.clip((dist - tac.follow_gap) / 100.0, -1.0, 1.0), 1.0)
    err = np.abs(wrap_angle(desired - view.heading))
    return np.where(err > math.radians(tac.slow_error), -1.0, thrust)


def _tactical(
    view: TeamView, cfg: ScenarioConfig, rng: np.random.Generator, tac: Tactics
) -> np.ndarray:
    """Pick the best-placed target, lag-pursue it, jam and turn away when exposed."""
    ev = _assess(view, cfg, tac)
    idx, has_target = _choose_target(view, ev, cfg, tac)
    desired = np.where(
        has_target, _attack_heading(view, idx, cfg, tac), _no_contact_heading(view, cfg)
    )
    desired, scout_jam = _unarmed_types(desired, view, *_nearest(view))
    desired = np.where(ev.evade, _evade_heading(view, ev, tac), desired)
    # Safety last, so that it overrides the fight: first collisions, then the boundary.
    desired = _avoid_collisions(desired, view, cfg, tac)
    desired = avoid_boundary(
        desired, view.pos, view.heading, view.speed, cfg, 100.0, view.ac.max_roll
    )
    act = np.empty((*view.alive.shape, 3))
    act[..., 0] = steer(desired, view, cfg)
    act[..., 1] = _thrust(view, desired, idx, ev, tac)
    act[..., 2] = np.where(ev.jam | scout_jam, 1.0, -1.0)
    return act


# --- policies ---------------------------------------------------------------------------

# The rungs that read the team's view; ``random``, the floor of the ladder (what an untrained
# policy does), needs only the team's size and is drawn in ``ScriptedPolicy.random_play``.
_RUNGS: dict[str, Rung] = {"greedy": _greedy, "tactical": _tactical}


@dataclass(frozen=True)
class ScriptedPolicy:
    """A ladder rung blended with random play; call it for one team's actions (B, n, 3).

    Each UAV each step follows the rung with probability ``strength`` and otherwise acts
    uniformly at random.  ``tactics`` tunes the tactical rung.
    """

    name: str
    strength: float = 1.0
    tactics: Tactics = TACTICS

    def __post_init__(self) -> None:
        if self.name not in LADDER:
            raise ValueError(f"name must be one of {LADDER}, got {self.name!r}")
        if not 0.0 <= self.strength <= 1.0:  # also rejects NaN
            raise ValueError(f"strength must be between 0 and 1, got {self.strength!r}")

    def __call__(
        self, state: BattleState, cfg: ScenarioConfig, team: str, rng: np.random.Generator
    ) -> np.ndarray:
        if team not in TEAMS:
            raise ValueError(f"team must be one of {TEAMS}, got {team!r}")
        if self.name == "random":
            return self.random_play(state.n_battles, cfg, team, rng)
        return self.on_view(team_view(state, cfg, team), cfg, rng)

    def random_play(
        self, n_battles: int, cfg: ScenarioConfig, team: str, rng: np.random.Generator
    ) -> np.ndarray:
        """The ``random`` rung's actions (B, n, 3) for ``n_battles`` battles."""
        own = cfg.n_red if team == "red" else cfg.n_blue
        return np.clip(random_actions(rng, (n_battles, own)), -1.0, 1.0)

    def on_view(self, view: TeamView, cfg: ScenarioConfig, rng: np.random.Generator) -> np.ndarray:
        """A rung that reads the team's view: its actions (B, n, 3) from ``view``."""
        act = _RUNGS[self.name](view, cfg, rng, self.tactics)
        if self.strength < 1.0:
            follow = rng.random(view.alive.shape) < self.strength
            act = np.where(follow[..., None], act, random_actions(rng, view.alive.shape))
        return np.clip(act, -1.0, 1.0)


def act_in_groups(
    policies: Sequence[ScriptedPolicy],
    groups: Sequence[np.ndarray],
    state: BattleState,
    cfg: ScenarioConfig,
    team: str,
    rng: np.random.Generator,
) -> list[np.ndarray]:
    """Each policy's actions for ``team`` in its own battles of ``state`` (``groups``, index
    arrays), the same as calling the policies in turn on ``state.take(group)``, from one
    team view of all the groups whose rungs read it (a league's anchors in one step)."""
    if team not in TEAMS:
        raise ValueError(f"team must be one of {TEAMS}, got {team!r}")
    reads = [p.name != "random" for p in policies]
    viewed = [g for g, r in zip(groups, reads, strict=True) if r]
    view = team_view(state, cfg, team, np.concatenate(viewed)) if viewed else None
    out, start = [], 0
    for policy, group, read in zip(policies, groups, reads, strict=True):
        if not read:
            out.append(policy.random_play(len(group), cfg, team, rng))
            continue
        assert view is not None
        part = slice(start, start + len(group))  # the group's battles lie together in the view
        out.append(policy.on_view(view.part(part), cfg, rng))
        start += len(group)
    return out


def make_policy(name: str, strength: float = 1.0) -> ScriptedPolicy:
    """The ladder rung ``name`` (one of ``LADDER``), followed with probability ``strength``
    in [0, 1] by each UAV each step and replaced by a uniform random action otherwise."""
    return ScriptedPolicy(name, float(strength))
