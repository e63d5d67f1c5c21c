"""Outcome and reward terms; each term is returned on its own so infos can report it.

Per UAV that was alive at the start of the step:
  kill      = w_kill  * enemies it shot down this step
  death     = -w_death if it was destroyed this step (missile, collision or boundary)
  outcome   = +w_win / -w_loss / w_draw on the final step, to every UAV alive at its start;
              -w_loss at once to a UAV that crashes (leaves the arena or collides), whatever
              the battle's result, and no other outcome: crashing out of a battle is never
              better than fighting it to a loss
  advantage = w_adv * (max_j A_ij - max_j A_ji),  A_ij = (1 + cos ac_ij)/2 * (1 + cos de_ij)/2
              over live enemies within radar range: 1 for a perfect tail position on j
  closing   = w_close * (v_i cos ac_ij - v_j cos de_ij) / (2 v_max) for the nearest enemy j:
              the rate at which the gap closes, in [-1, 1] before weighting
  boundary  = -w_boundary * clip(1 - d / margin, 0, 1), d the distance to the nearest arena
              edge after the move: 0 in the open, growing to 1 at the edge.  Not in the paper
              (weight 0 by default): a dense warning of the crash a fixed-wing UAV must start
              turning away from well before it happens (see docs/environment.md)
  lock      = w_lock / lock_steps if the UAV, with missiles left, brought a lock on an enemy one
              step closer to a shot (a lock fires at lock_steps): w_lock per shot taken.  Not in
              the paper (weight 0 by default): its "locking and tracking" stage as a dense
              signal, since a jamming UAV's locks reset (see docs/environment.md)
  shot      = w_shot * (p - shot_par) if the UAV fired, p its shot's hit probability (tail or
              not, jammed or not, 0 beyond the missile's reach): the kill's expectation at the
              moment of the choice, less the par a missile is worth.  Not in the paper (weight
              0 by default): it prices where a shot is taken from (see docs/environment.md)
  bait      = w_bait if the UAV fired at an enemy *committed* on one of its allies: the enemy
              armed, that ally inside its attack zone, the ally's nose outside its own attack
              cone on the enemy (``combat.committed_on``).  Not in the paper (weight 0 by
              default): it pays drag and bag, one UAV drawing an attack while another takes
              the shot (see docs/environment.md)
Red and blue may weigh the terms differently (``ScenarioConfig.blue_rewards``).
With ``zero_sum`` every UAV also gets ``-R_enemy / n_own`` (R_enemy the enemy team's summed reward,
n_own the own team's UAVs receiving reward this step), so the teams' totals cancel exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from envs.aircraft import PerUav
from envs.config import RewardConfig

WIN, DRAW, LOSS = 1, 0, -1

Weight = float | np.ndarray


@dataclass(frozen=True)
class Weights:
    """The reward weights per UAV: a float where both teams share it, else (A,) by team.

    Built once per scenario (``envs.core.tables``) from red's and blue's ``RewardConfig``.
    """

    kill: Weight
    death: Weight
    win: Weight
    loss: Weight
    draw: Weight
    advantage: Weight
    closing: Weight
    boundary: Weight
    boundary_margin: Weight
    lock: Weight
    shot: Weight
    shot_par: Weight
    bait: Weight
    zero_sum: bool

    @classmethod
    def of(cls, red_w: RewardConfig, blue_w: RewardConfig, red: np.ndarray) -> Weights:
        def per_uav(name: str) -> Weight:
            a, b = getattr(red_w, name), getattr(blue_w, name)
            return float(a) if a == b else np.where(red, float(a), float(b))

        names = [f.name for f in fields(cls) if f.name != "zero_sum"]
        return cls(**{n: per_uav(n) for n in names}, zero_sum=red_w.zero_sum)

    def __post_init__(self) -> None:  # which terms are on: asked every step, known once
        used = {f.name for f in fields(self) if f.name != "zero_sum" and _positive(self, f.name)}
        object.__setattr__(self, "_used", frozenset(used))

    def uses(self, name: str) -> bool:
        """Whether some UAV's weight for the term ``name`` is above 0."""
        return name in self._used  # type: ignore[attr-defined]


def _positive(w: Weights, name: str) -> bool:
    return bool(np.any(np.asarray(getattr(w, name)) > 0))


def outcome(
    alive: np.ndarray, team_onehot: np.ndarray, t: np.ndarray, max_steps: int, timeout_rule: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``done`` (B,), ``result`` (B, 2) and ``wiped`` (B,) for a batch.

    ``result`` is per (red, blue): +1 win, 0 draw, -1 loss, and 0 for battles not done;
    ``wiped`` marks battles that ended because a team has no UAV left.
    ``team_onehot`` (A, 2) is 1 in column 0 for red UAVs, in column 1 for blue ones.
    """
    left = alive.astype(np.float64) @ team_onehot  # (B, 2) survivors per team
    wiped = left.min(axis=1) == 0
    done = wiped | (t >= max_steps)
    lead = np.sign(left[:, 0] - left[:, 1])
    if timeout_rule == "draw":
        lead = lead * wiped
    red_result = (lead * done).astype(np.int8)
    return done, np.stack([red_result, -red_result], axis=1), wiped


def advantage_scores(
    cos_ac: np.ndarray, cos_de: np.ndarray, dist: np.ndarray, valid: np.ndarray, radar: PerUav
) -> tuple[np.ndarray, np.ndarray]:
    """Best positional advantage of each UAV over an enemy, and the worst threat against it."""
    score = (1.0 + cos_ac) * (1.0 + cos_de) * (0.25 * (valid & (dist <= radar)))
    return score.max(axis=2), score.max(axis=1)


def closing_rate(
    cos_ac: np.ndarray,
    cos_de: np.ndarray,
    dist: np.ndarray,
    speed: np.ndarray,
    valid: np.ndarray,
    v_max: float,
) -> np.ndarray:
    """Normalised closing speed on each UAV's nearest valid enemy, (B, A) in [-1, 1]."""
    masked = np.where(valid, dist, np.inf)
    nearest = np.argmin(masked, axis=2)
    b, a = speed.shape
    bi, ai = np.arange(b)[:, None], np.arange(a)[None, :]
    rate = speed * cos_ac[bi, ai, nearest] - speed[bi, nearest] * cos_de[bi, ai, nearest]
    return np.where(masked[bi, ai, nearest] < np.inf, rate * (0.5 / v_max), 0.0)


def edge_proximity(pos: np.ndarray, half: float, margin: Weight) -> np.ndarray:
    """(B, A) in [0, 1]: 0 farther than ``margin`` from every edge, 1 at or beyond an edge."""
    depth = half - np.abs(pos).max(axis=-1)
    return np.clip(1.0 - depth / margin, 0.0, 1.0)


def reward_terms(
    w: Weights,
    *,
    active: np.ndarray,
    kills: np.ndarray,
    died: np.ndarray,
    crashed: np.ndarray,
    agent_result: np.ndarray,
    done: np.ndarray,
    advantage: np.ndarray,
    threat: np.ndarray,
    closing: np.ndarray,
    red: np.ndarray,
    edge: np.ndarray | None = None,
    locking: np.ndarray | None = None,
    shot_odds: np.ndarray | None = None,
    bait_shots: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """All reward terms, each (B, A) float64 and zero for UAVs that were already down.

    ``crashed`` (B, A) marks UAVs destroyed this step by the arena edge or a collision;
    ``shot_odds`` (B, A) the hit probability of each UAV's shot this step, NaN where it did
    not fire (computed only when the shot term has a weight); ``bait_shots`` (B, A) the UAVs
    that fired at an enemy committed on an ally (only when the bait term has a weight).
    """
    if done.any():
        final = done[:, None] & active & ~crashed
        win = np.where(agent_result == WIN, w.win, np.where(agent_result == LOSS, -w.loss, w.draw))
        end = np.where(final, win, 0.0) - w.loss * crashed
    else:
        end = -w.loss * crashed
    terms = {
        "kill": w.kill * kills,
        "death": -w.death * died,
        "outcome": end,
        "advantage": w.advantage * (advantage - threat),
        "closing": w.closing * closing,
    }
    if edge is not None and w.uses("boundary"):
        terms["boundary"] = -w.boundary * edge
    if locking is not None and w.uses("lock"):
        terms["lock"] = w.lock * locking
    if shot_odds is not None and w.uses("shot"):
        terms["shot"] = np.where(np.isnan(shot_odds), 0.0, w.shot * (shot_odds - w.shot_par))
    if bait_shots is not None and w.uses("bait"):
        terms["bait"] = w.bait * bait_shots
    live = active.astype(np.float64)
    terms = {k: v * live for k, v in terms.items()}
    if w.zero_sum:
        raw = sum(terms.values())
        team_sum = np.stack([(raw * red).sum(1), (raw * ~red).sum(1)], axis=1)  # (B, 2)
        n_live = np.stack([(active & red).sum(1), (active & ~red).sum(1)], axis=1)
        enemy_share = team_sum[:, ::-1] / np.maximum(n_live, 1)
        per_agent = np.where(red[None], enemy_share[:, :1], enemy_share[:, 1:])
        terms["zero_sum"] = np.where(active, -per_agent, 0.0)
    return terms
