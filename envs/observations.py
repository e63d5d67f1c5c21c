"""Egocentric partial observations and the global state for centralized critics.

Every UAV gets the same fixed-size vector (K = max(N, M) slots per side):
  own      (10)        x/h, y/h, sin psi, cos psi, roll/roll_max, speed (scaled to [-1, 1]),
                       jammer on, jammed, missiles left / missiles, time left / max_steps
  allies   (K-1) x 7   mask, cos bearing, sin bearing, range/D, sin dpsi, cos dpsi, speed
  enemies  K x 9       mask, cos bearing, sin bearing, measured range/D, sin dpsi, cos dpsi,
                       min(measured range / d_r, 1), cos defend angle, lock progress
h is half the arena side, D its diagonal, the bearing is measured off the observer's nose
(positive to the right; its cosine is the cosine of the attack angle) and dpsi is the other
UAV's heading relative to the observer's.  Ranges appear twice for enemies: over the whole
arena (range/D) and finely inside radar range, where fights happen.  An ally slot is filled
when the ally is alive and in the observer's communication component, an enemy slot when the
enemy is in the team picture; a jammed observer sees enemies at its corrupted range (bearings
stay true).  Slots are in UAV-index order, or with ``ScenarioConfig.slot_order = "nearest"``
ordered by range, nearest first and empty slots last: slot 0 is then always the nearest
enemy, which a network need not learn to find among K interchangeable slots.
Empty slots and down UAVs are all zeros.  Every entry lies in [-1, 1].

With UAV types (``ScenarioConfig.type_features`` T > 0: more than one type flies) each UAV's
own block ends with its type as T one-hot columns, and every ally and enemy slot carries the
other UAV's type the same way (zeros where the slot is empty), after its first seven
features: ally slots are then 7 + T wide and enemy slots 9 + T.  Speeds, roll, missiles and
the fine range are scaled by the observed UAV's own type (its v_min..v_max, roll limit,
missiles at spawn, and the observer's radar range), so every entry stays in [-1, 1].
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from envs.aircraft import PerUav

if TYPE_CHECKING:  # for annotations only: at run time this module imports no simulator state
    from envs.geometry import Pairwise
    from envs.state import BattleState

OWN_FEATURES = (
    "x",
    "y",
    "sin_heading",
    "cos_heading",
    "roll",
    "speed",
    "jam_on",
    "jammed",
    "missiles",
    "time_left",
)
ALLY_FEATURES = (
    "mask",
    "bearing_cos",
    "bearing_sin",
    "range",
    "sin_rel_heading",
    "cos_rel_heading",
    "speed",
)
ENEMY_FEATURES = (
    "mask",
    "bearing_cos",
    "bearing_sin",
    "range",
    "sin_rel_heading",
    "cos_rel_heading",
    "near_range",
    "cos_defend",
    "lock",
)
STATE_FEATURES = (
    "alive",
    "x",
    "y",
    "sin_heading",
    "cos_heading",
    "roll",
    "speed",
    "jam_on",
    "jammed",
    "missiles",
)


def type_columns(n_types: int) -> tuple[str, ...]:
    """Names of the type one-hot columns (none for a single type)."""
    return tuple(f"type_{t}" for t in range(n_types))


def features(n_types: int = 0) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    """The own, ally-slot and enemy-slot feature names with ``n_types`` type columns."""
    kinds = type_columns(n_types)
    return (
        OWN_FEATURES + kinds,
        ALLY_FEATURES + kinds,
        ENEMY_FEATURES[:7] + kinds + ENEMY_FEATURES[7:],
    )


def slot_counts(max_team: int, k: int | None = None) -> tuple[int, int]:
    """Ally and enemy slots per UAV: K - 1 and K (K the larger team), or with ``k`` (the
    nearest k, ``ScenarioConfig.obs_k``) at most k of each."""
    allies, enemies = max_team - 1, max_team
    return (allies, enemies) if k is None else (min(k, allies), min(k, enemies))


def obs_dim(max_team: int, k: int | None = None, n_types: int = 0) -> int:
    allies, enemies = slot_counts(max_team, k)
    own, ally, enemy = features(n_types)
    return len(own) + allies * len(ally) + enemies * len(enemy)


# Features that change sign under the mirror x -> -x (headings psi -> -psi, roll -> -roll):
# east-west positions, sines of headings and of bearings.
_MIRRORED = {"x", "sin_heading", "roll", "bearing_sin", "sin_rel_heading"}


def mirror_signs(max_team: int, k: int | None = None, n_types: int = 0) -> np.ndarray:
    """(obs_dim,) of +/-1: multiplying an observation by it mirrors the battle east-west.

    A team trained on the west side sees a battle from the east side, mirrored, as the one it
    knows; its roll-rate command must then be negated too (``ACTION_MIRROR``).
    """

    def block(names: tuple[str, ...]) -> list[float]:
        return [-1.0 if n in _MIRRORED else 1.0 for n in names]

    allies, enemies = slot_counts(max_team, k)
    own, ally, enemy = features(n_types)
    signs = block(own) + block(ally) * allies + block(enemy) * enemies
    return np.asarray(signs, dtype=np.float32)


ACTION_MIRROR = np.array([-1.0, 1.0, 1.0], dtype=np.float32)  # roll rate, thrust, jammer


def state_dim(n_agents: int, n_types: int = 0) -> int:
    return n_agents * (len(STATE_FEATURES) + n_types) + 1


def slot_tables(n_red: int, n_blue: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat pair indices ``i * A + j`` behind each ally slot (A, K-1) and enemy slot (A, K).

    A padding slot (the observer's team or the enemy team is smaller than K) holds ``A * A``,
    the index of the all-zero pair that ``observe`` appends.
    """
    k = max(n_red, n_blue)
    red, blue = np.arange(n_red), n_red + np.arange(n_blue)
    a = n_red + n_blue
    allies = np.full((a, k - 1), a * a, dtype=np.int64)
    enemies = np.full((a, k), a * a, dtype=np.int64)
    for i in range(n_red + n_blue):  # built once per scenario, not on the hot path
        own, other = (red, blue) if i < n_red else (blue, red)
        mates = own[own != i]
        allies[i, : len(mates)] = i * (n_red + n_blue) + mates
        enemies[i, : len(other)] = i * (n_red + n_blue) + other
    return allies, enemies


def _clip1(x: np.ndarray) -> np.ndarray:
    """Clip to [-1, 1] in place (np.clip's wrapper costs more than the work on small arrays)."""
    return np.maximum(np.minimum(x, 1.0, out=x), -1.0, out=x)


def _own_speed(speed: np.ndarray, v_min: PerUav, v_max: PerUav) -> np.ndarray:
    return (speed - v_min) * (2.0 / np.maximum(v_max - v_min, 1e-9)) - 1.0


def observe(
    s: BattleState,
    pw: Pairwise,  # the pairwise geometry of s
    *,
    ally: np.ndarray,
    allies_flat: np.ndarray,
    enemies_flat: np.ndarray,
    half: float,
    max_roll: PerUav,
    v_min: PerUav,
    v_max: PerUav,
    missiles: PerUav,
    max_steps: int,
    lock_steps: int,
    radar_range: PerUav,
    nearest_first: bool = False,
    k: int | None = None,
    kinds: np.ndarray | None = None,
) -> np.ndarray:
    """Observations (B, A, obs_dim) float32 of every UAV; zeros for UAVs that are down.

    With ``nearest_first`` each UAV's ally and enemy slots are ordered by the range it
    knows, nearest first, empty slots last (``sort_slots``); otherwise by UAV index.  With
    ``k`` only the nearest k of each are kept (sorted so, whatever ``nearest_first`` says).

    A pair (i, j) is either allies or enemies, never both, so one pairwise feature array
    holds the ally features on ally pairs and the enemy features on enemy pairs; each slot
    block is then a single gather of it (``*_flat``: (A, S) indices into the flattened pair
    axes, ``A * A`` for padding), written in one copy.
    """
    b, a = s.alive.shape
    n_types = 0 if kinds is None else kinds.shape[1]
    n_own, n_pair = len(OWN_FEATURES) + n_types, len(ENEMY_FEATURES) + n_types
    n_ally_slots, n_enemy_slots = allies_flat.shape[1], enemies_flat.shape[1]
    inv_diag = 1.0 / (2.0 * np.sqrt(2.0) * half)
    alive = s.alive
    sin_h, cos_h = pw.sin_h, pw.cos_h
    speed_n = _own_speed(s.speed, v_min, v_max)

    # Masks: an ally in the observer's comm component, an enemy in its team picture.
    # Both are empty for a down observer (its reach and picture rows are).  Masks are float
    # so that no ufunc below mixes bool and float (numpy's casting loop is slow).
    mask = np.where(ally[None], s.reach & alive[:, None, :], s.picture).astype(np.float64)
    # Bearings are true (from the geometry); ranges are measured: a jammed observer
    # mis-measures enemy ranges, allies report their own positions.
    rng = np.where(ally[None], pw.dist, s.range_meas)
    inv_dist = mask / np.maximum(pw.dist, 1e-9)
    si, ci = sin_h[:, :, None], cos_h[:, :, None]
    sj, cj = sin_h[:, None, :], cos_h[:, None, :]
    # One spare all-zero pair at flat index A*A: padding slots gather it.
    flat_pairs = np.empty((b, a * a + 1, n_pair), dtype=np.float32)
    flat_pairs[:, -1] = 0.0
    pair = flat_pairs[:, :-1].reshape(b, a, a, n_pair)
    k_def = 7 + n_types  # the enemy slot's cos_defend column, lock after it
    pair[..., 0] = mask
    pair[..., 1] = pw.cos_ac * mask  # bearing off the nose: cos (= cos of the attack angle)
    pair[..., 2] = (ci * pw.dx - si * pw.dy) * inv_dist  # and sin, positive to the right
    pair[..., 3] = _clip1(rng * (inv_diag * mask))
    pair[..., 4] = (sj * ci - cj * si) * mask  # sin(psi_j - psi_i)
    pair[..., 5] = (cj * ci + sj * si) * mask  # cos(psi_j - psi_i)
    near = np.minimum(s.range_meas * (1.0 / radar_range), 1.0)  # fine range where it matters
    pair[..., 6] = np.where(ally[None], speed_n[:, None, :], near) * mask
    if kinds is not None:  # the other UAV's type, where it is known
        pair[..., 7:k_def] = kinds[None, None] * mask[..., None]
    # picture and lock are only ever set on enemy pairs, so these stay 0 for allies.  A lock
    # needs the shooter's own radar, so it lies in the picture; the mask states it here.
    pair[..., k_def] = pw.cos_de * s.picture
    pair[..., k_def + 1] = np.minimum(s.lock * (1.0 / lock_steps), 1.0) * s.picture

    n_ally = len(ALLY_FEATURES) + n_types
    sort = nearest_first or k is not None
    keep_a, keep_e = (
        slot_counts(n_enemy_slots, k) if k is not None else (n_ally_slots, n_enemy_slots)
    )
    obs = np.empty((b, a, n_own + keep_a * n_ally + keep_e * n_pair), dtype=np.float32)
    own = obs[..., :n_own]
    own[..., 0] = s.pos[..., 0] * (1.0 / half)
    own[..., 1] = s.pos[..., 1] * (1.0 / half)
    own[..., 2] = sin_h
    own[..., 3] = cos_h
    own[..., 4] = s.roll * (1.0 / max_roll)
    own[..., 5] = speed_n
    own[..., 6] = s.jam_on
    own[..., 7] = s.jammed
    own[..., 8] = s.missiles * (1.0 / np.maximum(missiles, 1))
    own[..., 9] = (1.0 - s.t * (1.0 / max_steps))[:, None]
    if kinds is not None:
        own[..., 10:] = kinds[None]
    own *= alive[..., None].astype(np.float32)

    ally_block = obs[..., n_own : n_own + keep_a * n_ally].reshape(b, a, keep_a, n_ally)
    enemy_block = obs[..., n_own + keep_a * n_ally :].reshape(b, a, keep_e, n_pair)
    # Sorted slots: the order comes from the range keys alone (``slot_order``), and only the
    # kept slots are gathered, never the whole block (the nearest 8 of 64 at 64 vs 64).
    key_flat = nearest_key(flat_pairs) if sort else None
    if key_flat is not None:
        # Row gathers from the pairs as one (B * (A * A + 1), F) table: each battle's rows
        # start at ``battle_rows`` (a gather of whole rows costs a sixth of take_along_axis's).
        table = flat_pairs.reshape(-1, n_pair)
        battle_rows = (np.arange(b) * (a * a + 1))[:, None, None]
    for block, flat, width, keep in (
        (ally_block, allies_flat, n_ally, keep_a),
        (enemy_block, enemies_flat, n_pair, keep_e),
    ):
        if not keep:
            continue
        if key_flat is None:
            block[...] = np.take(flat_pairs, flat, axis=1)[..., :width]
            continue
        order = np.argsort(np.take(key_flat, flat, axis=1), axis=2, kind="stable")[..., :keep]
        # chosen[b, i, s] = flat[i, order[b, i, s]]: the pair each kept slot shows
        chosen = np.take(flat.ravel(), order + (np.arange(a) * flat.shape[1])[:, None])
        block[...] = np.take(table, chosen + battle_rows, axis=0)[..., :width]
    return obs


def nearest_key(slots: np.ndarray) -> np.ndarray:
    """The sort key of slots (..., F): the range (feature 3) where the slot is filled (its
    mask, feature 0), 2 (after every range, which is at most 1) where it is empty.  The one
    rule of ``slot_order="nearest"`` and ``obs_k``, for ``observe`` and ``sort_slots``."""
    return np.where(slots[..., 0] > 0, slots[..., 3], 2.0)


def sort_slots(block: np.ndarray) -> None:
    """Reorder a slot block (B, A, S, F) in place by range (feature 3), nearest first.

    Filled slots (mask, feature 0, set) come before empty ones; ties keep the index order,
    so two UAVs at the same range never swap from one step to the next.  An enemy's range
    is the one the observer measures (a jammed observer may misorder them), an ally's the
    true one.
    """
    if block.shape[2] < 2:
        return
    order = np.argsort(nearest_key(block), axis=2, kind="stable")
    block[...] = np.take_along_axis(block, order[..., None], axis=2)


def global_state(
    s: BattleState,
    *,
    half: float,
    max_roll: PerUav,
    v_min: PerUav,
    v_max: PerUav,
    missiles: PerUav,
    max_steps: int,
    kinds: np.ndarray | None = None,
) -> np.ndarray:
    """True state (B, A * (10 + T) + 1) float32 for centralized critics (T type columns per
    UAV after its ten, none for one type); down UAVs are zeros."""
    b, a = s.alive.shape
    kind_cols = [] if kinds is None else [np.broadcast_to(col, (b, a)) for col in kinds.T]
    per = (
        np.stack(
            [
                s.alive,
                s.pos[..., 0] / half,
                s.pos[..., 1] / half,
                np.sin(s.heading),
                np.cos(s.heading),
                s.roll / max_roll,
                _own_speed(s.speed, v_min, v_max),
                s.jam_on,
                s.jammed,
                s.missiles / np.maximum(missiles, 1),
                *kind_cols,
            ],
            axis=-1,
        )
        * s.alive[..., None]
    )
    time_left = 1.0 - s.t[:, None] / max_steps
    return np.clip(np.concatenate([per.reshape(b, -1), time_left], axis=-1), -1, 1).astype(
        np.float32
    )
