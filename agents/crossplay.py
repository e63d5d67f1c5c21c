"""Cross-play: every pair of policies, both side assignments, fixed seeds, greedy actions.

    pair = play_pair(policy_a, policy_b, cfg, episodes=100, seeds=(0, 1))   # A's point of view
    table = PayoffTable.from_pairs(names, {(i, j): pair_ij, ...})        # antisymmetric
    m = table.payoff_matrix()         # (P, P): win rate - loss rate of the row policy

For one pair, A plays red against B as blue and then blue against B as red, on the same
spawns (the battles' keys come from the seed), so the map's red/blue asymmetry cancels.
The table holds only what was played: entry (i, j) is the pair's result from i's point of
view, and entry (j, i) is the same battles read from j's side (wins and losses swapped, the
reward difference negated): antisymmetric by construction, as a zero-sum table must be.
The diagonal (a policy against itself) is left unplayed.

Meta-game and ratings from a table: ``agents.metagame``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.evaluate import play_battles, wilson
from envs.config import ScenarioConfig
from envs.policy import Policy


@dataclass(frozen=True)
class PairResult:
    """A against B: counts from A's point of view, over every seed and both sides."""

    wins: int
    draws: int
    losses: int
    reward_diff_sum: float  # sum over battles of (A's team return - B's team return)
    reward_diff_sq: float  # sum of squares (for the interval)

    @property
    def episodes(self) -> int:
        return self.wins + self.draws + self.losses

    @property
    def payoff(self) -> float:
        """Win rate minus loss rate: the zero-sum value of the pair to A."""
        return (self.wins - self.losses) / self.episodes if self.episodes else math.nan

    @property
    def reward_diff(self) -> float:
        return self.reward_diff_sum / self.episodes if self.episodes else math.nan

    def reward_diff_ci95(self) -> tuple[float, float]:
        n = self.episodes
        if n < 2:
            return (math.nan, math.nan)
        mean = self.reward_diff
        var = max(0.0, (self.reward_diff_sq - n * mean * mean) / (n - 1))
        half = 1.96 * math.sqrt(var / n)
        return (mean - half, mean + half)

    def mirrored(self) -> PairResult:
        """The same battles from B's point of view."""
        return PairResult(
            wins=self.losses,
            draws=self.draws,
            losses=self.wins,
            reward_diff_sum=-self.reward_diff_sum,
            reward_diff_sq=self.reward_diff_sq,
        )

    def as_dict(self) -> dict[str, Any]:
        n = self.episodes
        return {
            "wins": self.wins,
            "draws": self.draws,
            "losses": self.losses,
            "episodes": n,
            "win_rate": self.wins / n if n else math.nan,
            "win_rate_ci95": list(wilson(self.wins, n)),
            "draw_rate": self.draws / n if n else math.nan,
            "loss_rate": self.losses / n if n else math.nan,
            "loss_rate_ci95": list(wilson(self.losses, n)),
            "reward_diff": self.reward_diff,
            "reward_diff_ci95": list(self.reward_diff_ci95()),
        }


def play_pair(
    policy_a: Policy,
    policy_b: Policy,
    cfg: ScenarioConfig,
    episodes: int,
    seeds: tuple[int, ...],
) -> PairResult:
    """A against B for ``episodes`` battles per seed on each side (needs equal team sizes)."""
    if cfg.n_red != cfg.n_blue:
        raise ValueError(f"cross-play needs equal teams, got {cfg.n_red} red vs {cfg.n_blue} blue")
    outcomes, diffs = [], []
    for seed in seeds:
        out, ret = play_battles(policy_a, policy_b, cfg, episodes, seed)  # A red
        outcomes.append(out[:, 0])
        diffs.append(ret[:, 0] - ret[:, 1])
        out, ret = play_battles(policy_b, policy_a, cfg, episodes, seed)  # A blue
        outcomes.append(out[:, 1])
        diffs.append(ret[:, 1] - ret[:, 0])
    o = np.concatenate(outcomes).astype(np.int64)
    d = np.concatenate(diffs)
    return PairResult(
        wins=int((o == 1).sum()),
        draws=int((o == 0).sum()),
        losses=int((o == -1).sum()),
        reward_diff_sum=float(d.sum()),
        reward_diff_sq=float((d * d).sum()),
    )


@dataclass(frozen=True)
class PayoffTable:
    """Results of every played pair; ``results[i][j]`` is i against j (None: not played)."""

    names: tuple[str, ...]
    results: tuple[tuple[PairResult | None, ...], ...]

    @classmethod
    def from_pairs(
        cls, names: list[str] | tuple[str, ...], pairs: dict[tuple[int, int], PairResult]
    ) -> PayoffTable:
        """Fill the table from pairs (i, j) with i < j, mirrored into (j, i)."""
        n = len(names)
        grid: list[list[PairResult | None]] = [[None] * n for _ in range(n)]
        for (i, j), r in pairs.items():
            if not 0 <= i < j < n:
                raise ValueError(f"pairs are (i, j) with 0 <= i < j < {n}, got {(i, j)}")
            grid[i][j] = r
            grid[j][i] = r.mirrored()
        return cls(tuple(names), tuple(tuple(row) for row in grid))

    def _matrix(self, value: str) -> np.ndarray:
        n = len(self.names)
        m = np.full((n, n), np.nan)
        for i in range(n):
            for j in range(n):
                r = self.results[i][j]
                if r is None or r.episodes == 0:
                    continue
                if value == "payoff":
                    m[i, j] = r.payoff
                elif value == "win_rate":
                    m[i, j] = r.wins / r.episodes
                elif value == "reward_diff":
                    m[i, j] = r.reward_diff
        return m

    def payoff_matrix(self) -> np.ndarray:
        """(P, P) zero-sum payoff of the row policy: win rate minus loss rate (diagonal 0)."""
        m = self._matrix("payoff")
        np.fill_diagonal(m, 0.0)
        return m

    def win_rates(self) -> np.ndarray:
        return self._matrix("win_rate")

    def reward_diffs(self) -> np.ndarray:
        return self._matrix("reward_diff")

    def as_dict(self) -> dict[str, Any]:
        return {
            "names": list(self.names),
            "results": [[None if r is None else r.as_dict() for r in row] for row in self.results],
            "payoff": _nan_to_none(self.payoff_matrix()),
        }


def _nan_to_none(m: np.ndarray) -> list[list[float | None]]:
    return [[None if not math.isfinite(x) else float(x) for x in row] for row in m]
