"""The batched battle core: ``reset`` and ``step`` over B battles at once, pure numpy.

    state = reset(cfg, rng, n_battles)
    state, result = step(state, actions, cfg)          # actions (B, A, 3) in [-1, 1]

Actions per UAV: (roll-rate command, thrust command, jammer switch: on when > 0).
Randomness comes from each battle's key (see ``envs.prng``), drawn from ``rng`` at reset, so
``step`` needs no generator and a battle never depends on the other battles of its batch.
With ``autoreset`` (the default) battles that end start a new episode in place; ``result.obs``
is then the first observation of that episode and ``result.final_obs`` the last one of the old.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from envs import combat, prng, sensing
from envs.aircraft import Aircraft, aircraft, pair_min, rows
from envs.config import ScenarioConfig
from envs.dynamics import integrate, roll_rate_for_error
from envs.geometry import Pairwise, pairwise
from envs.observations import global_state, obs_dim, observe, slot_tables, state_dim
from envs.rewards import (
    Weights,
    advantage_scores,
    closing_rate,
    edge_proximity,
    outcome,
    reward_terms,
)
from envs.state import BOUNDARY, COLLISION, MISSILE, BattleState

ACTION_DIM = 3


@dataclass(frozen=True)
class Tables:
    """Constants derived once per scenario: radians, cosines, team masks, slot indices."""

    cfg: ScenarioConfig
    red: np.ndarray  # (A,) bool
    team_onehot: np.ndarray  # (A, 2) float, columns (red, blue)
    far_diagonal: np.ndarray  # (A, A) float, 1e12 on the diagonal: masks self-distances
    ally: np.ndarray  # (A, A) bool, same team and i != j
    enemy: np.ndarray  # (A, A) bool
    allies_flat: np.ndarray  # (A, K-1) flat pair index i * A + j, A * A pads
    enemies_flat: np.ndarray  # (A, K)
    names: tuple[str, ...]
    half: float
    ac: Aircraft  # every UAV's aircraft rules (its type's), floats where all share them
    comm_range: float | np.ndarray  # (A, A) min of the two ends' comm ranges where types differ
    kind_onehot: np.ndarray | None  # (A, T) float type columns of observations (None: one type)
    top_speed: float  # the fastest UAV's v_max (ScenarioConfig.top_speed)
    jammers: np.ndarray | None  # (A,) bool, carries a jammer; None where every UAV does
    spawn_rows: np.ndarray  # (A,) int, rows of the UAV's team's spawn grid (spawn_layers)
    reach_in_step: float  # collision_radius + 2 top_speed dt: the fastest pair's closing
    obs_dim: int
    state_dim: int
    weights: Weights  # reward weights per UAV (red's and blue's)


@functools.lru_cache(maxsize=64)
def tables(cfg: ScenarioConfig) -> Tables:
    n, m = cfg.n_red, cfg.n_blue
    red = np.arange(n + m) < n
    same = red[:, None] == red[None, :]
    allies_flat, enemies_flat = slot_tables(n, m)
    ac = aircraft(cfg)
    n_types = cfg.type_features
    return Tables(
        cfg=cfg,
        red=red,
        team_onehot=np.stack([red, ~red], axis=1).astype(np.float64),
        far_diagonal=np.eye(n + m) * 1e12,
        ally=same & ~np.eye(n + m, dtype=bool),
        enemy=~same,
        allies_flat=allies_flat,
        enemies_flat=enemies_flat,
        names=tuple([f"red_{i}" for i in range(n)] + [f"blue_{j}" for j in range(m)]),
        half=cfg.arena_size / 2.0,
        ac=ac,
        comm_range=pair_min(ac.comm_range),
        kind_onehot=np.eye(n_types)[ac.kind] if n_types else None,
        top_speed=cfg.top_speed,
        jammers=None if ac.every_jammer else np.asarray(ac.jammer) > 0,
        spawn_rows=np.where(red, cfg.spawn_layers(n), cfg.spawn_layers(m)),
        reach_in_step=cfg.spawn_gap,
        obs_dim=obs_dim(cfg.max_team, cfg.obs_k, n_types),
        state_dim=state_dim(n + m, n_types),
        weights=Weights.of(cfg.rewards, cfg.team_rewards("blue"), red),
    )


@dataclass(frozen=True)
class StepResult:
    """What one step of B battles produced; arrays are (B, A) unless noted."""

    obs: np.ndarray  # (B, A, O) float32, observation to act on next
    final_obs: np.ndarray  # (B, A, O) float32, observation at the end of this step, before reset
    reward: np.ndarray  # float32, sum of the terms
    terms: dict[str, np.ndarray]  # each reward term, float64
    active: np.ndarray  # bool, UAV was alive at the start of the step (acted, got reward)
    terminated: np.ndarray  # bool, UAV destroyed, or its battle won/lost/drawn by elimination
    truncated: np.ndarray  # bool, live UAV at the step limit
    done: np.ndarray  # (B,) bool, battle ended this step
    outcome: np.ndarray  # (B, 2) int8 for (red, blue): +1 win, 0 draw, -1 loss; 0 if not done
    length: np.ndarray  # (B,) int32, steps of the episode so far (its length where done)
    kills: np.ndarray  # int32, enemies shot down by the UAV this step
    fired: np.ndarray  # bool, UAV fired a missile
    target: np.ndarray  # int64, agent index it fired at (where fired)
    hit: np.ndarray  # bool, that missile hit
    died: np.ndarray  # bool, destroyed this step
    ended: BattleState | None  # state at the end of the step, before any reset (autoreset only)


def reset(cfg: ScenarioConfig, rng: np.random.Generator, n_battles: int) -> BattleState:
    """B fresh battles with keys drawn from ``rng``."""
    keys = rng.integers(0, 2**64, size=n_battles, dtype=np.uint64, endpoint=False)
    return reset_from_keys(cfg, keys)


def reset_from_keys(
    cfg: ScenarioConfig, keys: np.ndarray, episode: np.ndarray | None = None
) -> BattleState:
    """Fresh battles whose spawn is fixed by ``keys`` (B,) uint64.

    Red spawns in a strip along the west edge facing east, blue along the east edge facing
    west.  Each team's strip is a grid of ``cfg.spawn_layers(n)`` rows in depth (one up to
    36 UAVs in the default arena) with a band along y per UAV of a row; each battle shuffles
    the UAVs over the cells, so agent ids carry no fixed place, and jitters each inside its
    cell by at most what keeps two UAVs of a team ``cfg.spawn_gap`` apart: no pair can meet
    in the first step.
    """
    tb = tables(cfg)
    b, n, m = len(keys), cfg.n_red, cfg.n_blue
    a = n + m
    zero_t = np.zeros(b, dtype=np.int32)
    u = prng.uniform(keys, zero_t, prng.SPAWN, (5, a))
    inner = tb.half - cfg.spawn_margin
    # Cells shuffled per battle and team: rank p goes to row p % rows, band p // rows.
    order = np.empty((b, a), dtype=np.int64)
    order[:, :n] = np.argsort(u[:, 0, :n], axis=1)
    order[:, n:] = np.argsort(u[:, 0, n:], axis=1)
    rows, gap = tb.spawn_rows, tb.reach_in_step  # the spawn gap: no first step can collide
    band = cfg.spawn_width / -(-np.where(tb.red, n, m) // rows)
    jitter = np.minimum(0.7, 1.0 - gap / band)
    y = -inner + (order // rows + 0.5 + jitter * (u[:, 1] - 0.5)) * band
    # One row: anywhere in the strip's depth; several: each row's cell, jittered as the bands.
    cell = cfg.spawn_depth / rows
    depth = np.where(
        rows == 1,
        u[:, 2] * cfg.spawn_depth,
        (order % rows + 0.5 + np.minimum(0.7, 1.0 - gap / cell) * (u[:, 2] - 0.5)) * cell,
    )
    x = np.where(tb.red, -inner + depth, inner - depth)
    spread = math.radians(cfg.spawn_heading_spread)
    heading = np.where(tb.red, math.pi / 2, -math.pi / 2) + spread * (2.0 * u[:, 3] - 1.0)
    return build_state(
        cfg,
        np.stack([x, y], axis=-1),
        heading,
        keys=np.asarray(keys, dtype=np.uint64),
        episode=episode,
    )


def build_state(
    cfg: ScenarioConfig,
    pos: np.ndarray,
    heading: np.ndarray,
    *,
    speed: np.ndarray | None = None,
    roll: np.ndarray | None = None,
    alive: np.ndarray | None = None,
    missiles: np.ndarray | None = None,
    jam_on: np.ndarray | None = None,
    keys: np.ndarray | None = None,
    episode: np.ndarray | None = None,
) -> BattleState:
    """A state at t = 0 from given kinematics (B, A, ...), with sensing filled in.

    Used by ``reset`` and for hand-built situations (tests, scenario editors).  Speeds
    default to each UAV's ``v_init``, roll to 0, everyone alive with its type's missiles and
    jammers off.
    """
    b, a = heading.shape
    tb = tables(cfg)
    if a != len(tb.names):
        raise ValueError(f"expected {len(tb.names)} UAVs (n_red + n_blue), got {a}")
    alive = np.ones((b, a), dtype=bool) if alive is None else np.asarray(alive, dtype=bool)
    jam_on = np.zeros((b, a), dtype=bool) if jam_on is None else np.asarray(jam_on, dtype=bool)
    jam_on = jam_on & alive if tb.jammers is None else jam_on & alive & tb.jammers
    pos = np.asarray(pos, dtype=np.float64)
    heading = np.asarray(heading, dtype=np.float64)
    pw = pairwise(pos, heading)
    jammed = sensing.jammed_by(pw.dist, tb.enemy, alive, jam_on, rows(tb.ac.jam_range))
    det = sensing.detections(
        pw.dist, tb.enemy, alive, jam_on, rows(tb.ac.radar_range), cfg.jam_detect_range
    )
    adjacency, reach, picture = _picture(pw, alive, tb, det)
    return BattleState(
        pos=pos,
        heading=heading,
        roll=np.zeros((b, a)) if roll is None else np.asarray(roll, dtype=np.float64),
        speed=np.broadcast_to(tb.ac.v_init, (b, a)).astype(np.float64)
        if speed is None
        else np.asarray(speed, np.float64),
        alive=alive,
        missiles=np.broadcast_to(tb.ac.missiles, (b, a)).astype(np.int32)
        if missiles is None
        else np.asarray(missiles, dtype=np.int32),
        jam_on=jam_on,
        lock=np.zeros((b, a, a), dtype=np.int32),
        kills=np.zeros((b, a), dtype=np.int32),
        death_cause=np.zeros((b, a), dtype=np.int8),
        jammed=jammed,
        range_meas=pw.dist,
        adjacency=adjacency,
        reach=reach,
        picture=picture,
        t=np.zeros(b, dtype=np.int32),
        key=np.zeros(b, dtype=np.uint64) if keys is None else np.asarray(keys, np.uint64),
        episode=np.zeros(b, dtype=np.int64) if episode is None else np.asarray(episode),
    )


def _picture(
    pw: Pairwise, alive: np.ndarray, tb: Tables, detected: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Comm links, their transitive reach and the team picture built from ``detected``."""
    adjacency = sensing.links(pw.dist, tb.ally, alive, tb.comm_range)
    reach = sensing.reach(adjacency, alive)
    return adjacency, reach, sensing.team_picture(detected, reach)


def check_actions(actions: np.ndarray, alive: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """Validate (B, A, 3) actions of live UAVs and clip them to [-1, 1]."""
    actions = np.asarray(actions, dtype=np.float64)
    want = (*alive.shape, ACTION_DIM)
    if actions.shape != want:
        raise ValueError(
            f"actions must have shape {want} (battles, agents, 3), got {actions.shape}"
        )
    finite = np.isfinite(actions)
    if not finite.all():
        bad = alive & ~finite.all(axis=-1)
        if bad.any():
            b, i = np.argwhere(bad)[0]
            raise ValueError(
                f"action of agent {names[i]} in battle {b} is not finite: {actions[b, i].tolist()}"
            )
        actions = np.where(finite, actions, 0.0)  # a down UAV's action is ignored
    return np.maximum(np.minimum(actions, 1.0), -1.0)


def step(
    state: BattleState, actions: np.ndarray, cfg: ScenarioConfig, *, autoreset: bool = True
) -> tuple[BattleState, StepResult]:
    """Advance every battle one step: move, sense, fight, score, observe (and reset if over)."""
    tb = tables(cfg)
    act = check_actions(actions, state.alive, tb.names)
    active = state.alive
    u_roll = act[..., 0]
    if cfg.action_mode == "heading":  # the autopilot: roll onto the commanded heading
        # The command is the offset off the nose, u * 180 deg, and its sign the way to turn:
        # it is not wrapped (a wrapped -180 deg would read +180 and turn the other way).
        u_roll = roll_rate_for_error(
            u_roll * math.pi, state.roll, state.speed, cfg, tb.ac.max_roll, tb.ac.max_roll_rate
        )
    ac = tb.ac
    pos, heading, roll, speed = integrate(
        state.pos,
        state.heading,
        state.roll,
        state.speed,
        u_roll,
        act[..., 1],
        active,
        dt=cfg.dt,
        max_roll=ac.max_roll,
        max_roll_rate=ac.max_roll_rate,
        mass=ac.mass,
        max_thrust=ac.max_thrust,
        drag_coef=ac.drag_coef,
        v_min=ac.v_min,
        v_max=ac.v_max,
        gravity=cfg.gravity,
    )
    jam_on = active & (act[..., 2] > 0.0)
    if tb.jammers is not None:  # a type without a jammer ignores the switch
        jam_on &= tb.jammers
    pw = pairwise(pos, heading)

    # Crashes first: leaving the arena or colliding takes a UAV out before it can fire.
    boundary = combat.out_of_arena(pos, active, tb.half)
    # Swept collision check, only where some pair ended the step close enough to have met.
    if (pw.dist + tb.far_diagonal < tb.reach_in_step).any():
        x0, y0 = state.pos[..., 0], state.pos[..., 1]
        min_dist = combat.closest_approach(
            x0[:, None, :] - x0[:, :, None], y0[:, None, :] - y0[:, :, None], pw.dx, pw.dy
        )
        crash = combat.collided(min_dist, active, cfg.collision_radius) & ~boundary
    else:
        crash = np.zeros_like(active)
    flying = active & ~boundary & ~crash

    t = state.t + 1
    jammed, range_meas = _jamming(state.key, t, pw, flying, jam_on, tb)
    # Radar on the post-move geometry: a fire control locks only on what its own radar
    # detects this step (a jammed range reading alone is not a track).
    detected = sensing.detections(
        pw.dist, tb.enemy, flying, jam_on & flying, rows(ac.radar_range), cfg.jam_detect_range
    )
    lock, fired, target, hit, shot_down, locking, shot_odds = _fight(
        state, t, pw, flying, jam_on, jammed, range_meas, detected, tb
    )
    bait_shots = None
    if tb.weights.uses("bait"):  # the term is reported, zeros included, while it has a weight
        bait_shots = (
            _bait_shots(pw, flying & (state.missiles > 0), flying, fired, target, tb)
            if fired.any()
            else np.zeros_like(fired)
        )
    alive = flying & ~shot_down
    if shot_down.any():  # detection needs both ends alive; nothing else changes with a shot
        detected = detected & alive[:, :, None] & alive[:, None, :]

    died = active & ~alive
    cause = np.where(boundary, BOUNDARY, np.where(crash, COLLISION, MISSILE))
    death_cause = np.where(died, cause, state.death_cause).astype(np.int8)
    kills = hit.astype(np.int32)

    # Outcome and rewards on the post-step geometry.
    done, result, wiped = outcome(alive, tb.team_onehot, t, cfg.max_steps, cfg.timeout_rule)
    agent_result = np.where(tb.red[None], result[:, :1], result[:, 1:])
    valid = tb.enemy[None] & alive[:, :, None] & alive[:, None, :]
    adv, threat = advantage_scores(pw.cos_ac, pw.cos_de, pw.dist, valid, rows(ac.radar_range))
    closing = closing_rate(pw.cos_ac, pw.cos_de, pw.dist, speed, valid, tb.top_speed)
    terms = reward_terms(
        tb.weights,
        active=active,
        kills=kills,
        died=died,
        crashed=boundary | crash,
        agent_result=agent_result,
        done=done,
        advantage=adv,
        threat=threat,
        closing=closing,
        red=tb.red,
        edge=(
            edge_proximity(pos, tb.half, tb.weights.boundary_margin)
            if tb.weights.uses("boundary")
            else None
        ),
        locking=None if locking is None else locking * (1.0 / cfg.lock_steps),
        shot_odds=shot_odds,
        bait_shots=bait_shots,
    )
    reward = functools.reduce(np.add, terms.values()).astype(np.float32)

    adjacency, reach, picture = _picture(pw, alive, tb, detected)
    new = BattleState(
        pos=pos,
        heading=heading,
        roll=roll,
        speed=speed,
        alive=alive,
        missiles=state.missiles - fired.astype(np.int32),
        jam_on=jam_on & alive,
        lock=lock,
        kills=state.kills + kills,
        death_cause=death_cause,
        jammed=jammed,
        range_meas=range_meas,
        adjacency=adjacency,
        reach=reach,
        picture=picture,
        t=t,
        key=state.key,
        episode=state.episode,
    )
    final_obs = _observe(new, pw, tb)
    terminated = died | (active & wiped[:, None])
    truncated = alive & (done & ~wiped)[:, None]

    obs, ended = final_obs, None
    if autoreset and done.any():
        ended = new
        new, obs = _reset_done(new, done, final_obs, cfg)
    return new, StepResult(
        obs=obs,
        final_obs=final_obs,
        reward=reward,
        terms=terms,
        active=active,
        terminated=terminated,
        truncated=truncated,
        done=done,
        outcome=result,
        length=t,
        kills=kills,
        fired=fired,
        target=target,
        hit=hit,
        died=died,
        ended=ended,
    )


def _jamming(
    key: np.ndarray,
    t: np.ndarray,
    pw: Pairwise,
    flying: np.ndarray,
    jam_on: np.ndarray,
    tb: Tables,
) -> tuple[np.ndarray, np.ndarray]:
    """Who is jammed this step and the ranges everyone measures (true where not jammed)."""
    cfg = tb.cfg
    jammed = sensing.jammed_by(pw.dist, tb.enemy, flying, jam_on, rows(tb.ac.jam_range))
    if not jammed.any():  # nothing to corrupt: skip the draws (they are counter-based)
        return jammed, pw.dist
    noise = prng.uniform(key, t, prng.JAM_NOISE, pw.dist.shape[1:])
    return jammed, sensing.measured_range(pw.dist, jammed, noise, cfg.jam_range_error)


def _fight(
    state: BattleState,
    t: np.ndarray,
    pw: Pairwise,
    flying: np.ndarray,
    jam_on: np.ndarray,
    jammed: np.ndarray,
    range_meas: np.ndarray,
    detected: np.ndarray,
    tb: Tables,
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None
]:
    """Locks, shots and hits: (lock, fired, target, hit, shot_down, locking, shot_odds).

    A lock grows only on an enemy the shooter's own radar ``detected`` this step (B, A, A):
    a jammed range that reads inside the attack zone is no track of an enemy out of radar
    range.

    ``locking`` (B, A) marks an armed UAV whose lock on some enemy grew this step toward a
    shot (to at most ``lock_steps``, where it fires): the lock reward term's event, computed
    only when that term has a weight (None otherwise).  ``shot_odds`` (B, A) is the hit
    probability of each shot fired this step, NaN where none was: the shot term's input,
    likewise computed only when that term has a weight.
    """
    cfg, ac = tb.cfg, tb.ac
    # A jamming UAV cannot hold a lock.
    tracking = detected & ~jam_on[:, :, None]  # detections are of live enemies only
    zone = combat.in_attack_zone(range_meas, pw.cos_ac, rows(ac.attack_range), rows(ac.cos_attack))
    lock = combat.update_locks(state.lock, zone & tracking)
    armed = flying & (state.missiles > 0)
    locking = (
        armed & ((lock > state.lock) & (lock <= cfg.lock_steps)).any(axis=-1)
        if tb.weights.uses("lock")
        else None
    )
    fired, target = combat.choose_shots(lock, pw.cos_ac, armed, cfg.lock_steps)
    priced = tb.weights.uses("shot")
    if not fired.any():
        none = np.zeros_like(fired)
        odds = np.full(fired.shape, np.nan) if priced else None
        return lock, fired, target, none, none, locking, odds
    pick = (np.arange(len(t))[:, None], np.arange(fired.shape[1]), target)
    # The target's tail zone: its own vulnerable range and cone (the j axis).
    tail = combat.in_vulnerable_zone(pw.dist, pw.cos_de, ac.vulnerable_range, ac.cos_vulnerable)
    # A jammed fire control may fire beyond the missile's reach: such a shot always misses.
    reachable = pw.dist[pick] <= ac.attack_range
    p = (
        np.where(tail[pick], ac.p_hit_tail, ac.p_hit)
        * np.where(jammed, cfg.jam_hit_factor, 1.0)
        * reachable
    )
    rolls = prng.uniform(state.key, t, prng.HIT_ROLL, fired.shape[1:])
    hit, shot_down, shot_at = combat.resolve_shots(fired, target, p, rolls)
    shot_down &= flying
    # A shot spends the lock; locks on or by a downed UAV are gone.
    alive = flying & ~shot_down
    lock = lock * (~shot_at & alive[:, :, None] & alive[:, None, :])
    odds = np.where(fired, p, np.nan) if priced else None
    return lock, fired, target, hit, shot_down, locking, odds


def _bait_shots(
    pw: Pairwise,
    armed: np.ndarray,
    flying: np.ndarray,
    fired: np.ndarray,
    target: np.ndarray,
    tb: Tables,
) -> np.ndarray:
    """(B, A): the shots of this step at an enemy committed on an ally of the shooter, on the
    geometry they were resolved with (the bait term's event)."""
    ac = tb.ac
    committed = combat.committed_on(
        pw.dist,
        pw.cos_ac,
        armed,
        flying,
        tb.enemy,
        rows(ac.attack_range),
        rows(ac.cos_attack),
        ac.cos_attack,  # the ally's own cone: its nose is off the enemy
    )
    return combat.shots_at_committed(committed, fired, target)


def _reset_done(
    state: BattleState, done: np.ndarray, obs: np.ndarray, cfg: ScenarioConfig
) -> tuple[BattleState, np.ndarray]:
    idx = np.flatnonzero(done)
    episode = state.episode[idx] + 1
    fresh = reset_from_keys(cfg, prng.next_keys(state.key[idx], episode), episode)
    obs = obs.copy()
    obs[idx] = observations(fresh, cfg)
    return state.put(idx, fresh), obs


def _observe(s: BattleState, pw: Pairwise, tb: Tables) -> np.ndarray:
    cfg = tb.cfg
    return observe(
        s,
        pw,
        ally=tb.ally,
        allies_flat=tb.allies_flat,
        enemies_flat=tb.enemies_flat,
        half=tb.half,
        max_roll=tb.ac.max_roll,
        v_min=tb.ac.v_min,
        v_max=tb.ac.v_max,
        missiles=tb.ac.missiles,
        max_steps=cfg.max_steps,
        lock_steps=cfg.lock_steps,
        radar_range=rows(tb.ac.radar_range),
        nearest_first=cfg.slot_order == "nearest",
        k=cfg.obs_k,
        kinds=tb.kind_onehot,
    )


def observations(state: BattleState, cfg: ScenarioConfig) -> np.ndarray:
    """Observations (B, A, O) of a state, e.g. right after ``reset``."""
    return _observe(state, pairwise(state.pos, state.heading), tables(cfg))


def global_states(state: BattleState, cfg: ScenarioConfig) -> np.ndarray:
    """Global states (B, A * (10 + T) + 1) for centralized critics (T type columns)."""
    tb = tables(cfg)
    return global_state(
        state,
        half=tb.half,
        max_roll=tb.ac.max_roll,
        v_min=tb.ac.v_min,
        v_max=tb.ac.v_max,
        missiles=tb.ac.missiles,
        max_steps=cfg.max_steps,
        kinds=tb.kind_onehot,
    )
