"""The battle state: a dataclass of arrays with a leading battle axis B and agent axis A = N + M.

Agents ``0 .. N-1`` are red and ``N .. N+M-1`` blue.  Pairwise arrays are indexed
``[b, i, j]`` with ``i`` the observer or shooter and ``j`` the other UAV.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

# death_cause codes
ALIVE, MISSILE, COLLISION, BOUNDARY = 0, 1, 2, 3
DEATH_CAUSES = {ALIVE: "alive", MISSILE: "missile", COLLISION: "collision", BOUNDARY: "boundary"}


@dataclass(frozen=True)
class BattleState:
    pos: np.ndarray  # (B, A, 2) float64, metres; x east, y north
    heading: np.ndarray  # (B, A) float64, radians in (-pi, pi], 0 = north, clockwise positive
    roll: np.ndarray  # (B, A) float64, radians, |roll| <= max_roll; positive = right wing down
    speed: np.ndarray  # (B, A) float64, m/s in [v_min, v_max]
    alive: np.ndarray  # (B, A) bool
    missiles: np.ndarray  # (B, A) int32, missiles left
    jam_on: np.ndarray  # (B, A) bool, jammer switched on during the last step
    lock: np.ndarray  # (B, A, A) int32, consecutive steps target j held in i's attack zone
    kills: np.ndarray  # (B, A) int32, enemies shot down by i this episode
    death_cause: np.ndarray  # (B, A) int8, one of DEATH_CAUSES
    jammed: np.ndarray  # (B, A) bool, i's range measurements are corrupted this step
    range_meas: np.ndarray  # (B, A, A) float64, range to j as i measures it (m)
    adjacency: np.ndarray  # (B, A, A) bool, direct communication links between live allies
    reach: np.ndarray  # (B, A, A) bool, j is in i's communication component (i reaches i)
    picture: np.ndarray  # (B, A, A) bool, live enemy j is in i's team picture
    t: np.ndarray  # (B,) int32, steps taken this episode
    key: np.ndarray  # (B,) uint64, the battle's random key for this episode
    episode: np.ndarray  # (B,) int64, episodes started in this battle slot

    @property
    def n_battles(self) -> int:
        return int(self.t.shape[0])

    def take(self, idx: np.ndarray) -> BattleState:
        """The battles at ``idx`` (indices or a boolean mask), as a new state."""
        return BattleState(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)})

    def put(self, idx: np.ndarray, sub: BattleState) -> BattleState:
        """A copy of this state with the battles at ``idx`` replaced by ``sub``."""
        out = {}
        for f in dataclasses.fields(self):
            arr = getattr(self, f.name).copy()
            arr[idx] = getattr(sub, f.name)
            out[f.name] = arr
        return BattleState(**out)

    @staticmethod
    def concat(states: list[BattleState]) -> BattleState:
        return BattleState(
            **{
                f.name: np.concatenate([getattr(s, f.name) for s in states])
                for f in dataclasses.fields(BattleState)
            }
        )
