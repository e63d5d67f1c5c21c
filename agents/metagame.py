"""What a cross-play table says: the meta-game's Nash equilibrium and ratings per policy.

    x, y, value = solve_zero_sum(table.payoff_matrix())    # mixed strategies, game value
    game = population_game(table, ["maddpg-s0", ...], ["masac-s0", ...])
    ratings = rate(table)                                  # Weng-Lin (openskill) per policy

The meta-game is the zero-sum matrix game whose entry (i, j) is the row policy's win rate
minus its loss rate against the column policy (``PayoffTable.payoff_matrix``).  Its Nash
equilibrium, found by linear programming (scipy's HiGHS), turns "converges to a Nash
equilibrium" into numbers: which policies carry weight in the equilibrium mixture and the
game's value.  Between two populations (say every MADDPG checkpoint against every MASAC
one), the value says which population is stronger: above 0 the rows', below 0 the columns'.

Ratings use openskill's Plackett-Luce model (a maintained Bayesian rating library in the
TrueSkill family, with draws): every battle of the table is one match, replayed in a fixed
round-robin order (the k-th battle of every pair in round k) so that no pair is rated all
at once.  A rating is ``mu`` with uncertainty ``sigma``; ``ordinal = mu - 3 sigma`` is the
conservative value to rank by.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.crossplay import PayoffTable


def solve_zero_sum(payoff: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Row and column equilibrium mixtures and the value of the zero-sum game ``payoff``
    (entries are the row player's gains).  Unplayed entries (NaN) are not allowed."""
    m = np.asarray(payoff, dtype=np.float64)
    if m.ndim != 2 or min(m.shape) == 0:
        raise ValueError(f"payoff must be a non-empty matrix, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("payoff has unplayed (NaN) entries: play every pair first")
    x, v = _maximin(m)
    y, w = _maximin(-m.T)
    # Both LPs solve the same game: the row's value and minus the column's agree.
    if abs(v + w) > 1e-6:
        raise RuntimeError(f"the two linear programs disagree: {v} vs {-w}")
    return x, y, float(v)


def _maximin(m: np.ndarray) -> tuple[np.ndarray, float]:
    """max over mixtures x of min over columns j of (x @ m)[j]."""
    from scipy.optimize import linprog

    n_rows, n_cols = m.shape
    cost = np.zeros(n_rows + 1)
    cost[-1] = -1.0  # maximise v
    # For each column j: v - sum_i x_i m_ij <= 0
    a_ub = np.hstack([-m.T, np.ones((n_cols, 1))])
    a_eq = np.hstack([np.ones((1, n_rows)), np.zeros((1, 1))])
    res = linprog(
        cost,
        A_ub=a_ub,
        b_ub=np.zeros(n_cols),
        A_eq=a_eq,
        b_eq=[1.0],
        bounds=[(0, None)] * n_rows + [(None, None)],
        method="highs",
    )
    if not res.success:
        raise RuntimeError(f"linear program failed: {res.message}")
    x = np.clip(res.x[:n_rows], 0.0, None)
    return x / x.sum(), float(res.x[-1])


@dataclass(frozen=True)
class Equilibrium:
    rows: tuple[str, ...]
    cols: tuple[str, ...]
    row_mixture: tuple[float, ...]
    col_mixture: tuple[float, ...]
    value: float  # the rows' expected payoff (win rate - loss rate) at the equilibrium

    def as_dict(self) -> dict[str, Any]:
        return {
            "rows": dict(zip(self.rows, self.row_mixture, strict=True)),
            "cols": dict(zip(self.cols, self.col_mixture, strict=True)),
            "value": self.value,
        }


def population_game(
    table: PayoffTable, rows: list[str] | None = None, cols: list[str] | None = None
) -> Equilibrium:
    """The meta-game between two sets of the table's policies (default: all against all)."""
    names = list(table.names)
    rows = names if rows is None else rows
    cols = names if cols is None else cols
    unknown = [n for n in rows + cols if n not in names]
    if unknown:
        raise ValueError(f"not in the table: {unknown}; the table has {names}")
    m = table.payoff_matrix()
    ri = [names.index(n) for n in rows]
    ci = [names.index(n) for n in cols]
    x, y, v = solve_zero_sum(m[np.ix_(ri, ci)])
    return Equilibrium(
        tuple(rows), tuple(cols), tuple(map(float, x)), tuple(map(float, y)), float(v)
    )


@dataclass(frozen=True)
class Rating:
    name: str
    mu: float
    sigma: float

    @property
    def ordinal(self) -> float:
        return self.mu - 3.0 * self.sigma

    def as_dict(self) -> dict[str, float | str]:
        return {"name": self.name, "mu": self.mu, "sigma": self.sigma, "ordinal": self.ordinal}


def rate(table: PayoffTable) -> list[Rating]:
    """A Plackett-Luce rating per policy from every battle of the table, best first."""
    from openskill.models import PlackettLuce

    model = PlackettLuce()
    ratings = {name: model.rating(name=name) for name in table.names}
    # Each played pair once (i < j), as a sequence of A's results: wins, draws, losses
    # spread evenly through it so that the order within a pair carries no trend.
    sequences = []
    n = len(table.names)
    for i in range(n):
        for j in range(i + 1, n):
            r = table.results[i][j]
            if r is not None and r.episodes:
                sequences.append((i, j, _spread(r.wins, r.draws, r.losses)))
    longest = max((len(s) for _, _, s in sequences), default=0)
    for k in range(longest):
        for i, j, seq in sequences:
            if k >= len(seq):
                continue
            a, b = table.names[i], table.names[j]
            ranks = {1: [0.0, 1.0], 0: [0.0, 0.0], -1: [1.0, 0.0]}[seq[k]]
            [[ra], [rb]] = model.rate([[ratings[a]], [ratings[b]]], ranks=ranks)
            ratings[a], ratings[b] = ra, rb
    out = [Rating(name, float(r.mu), float(r.sigma)) for name, r in ratings.items()]
    return sorted(out, key=lambda r: -r.ordinal)


def _spread(wins: int, draws: int, losses: int) -> list[int]:
    """Outcomes +1/0/-1 in the given counts, interleaved evenly (deterministic)."""
    total = wins + draws + losses
    if total == 0:
        return []
    keys = []
    for value, count in ((1, wins), (0, draws), (-1, losses)):
        keys += [((k + 0.5) / count, value) for k in range(count)]
    return [v for _, v in sorted(keys)]
