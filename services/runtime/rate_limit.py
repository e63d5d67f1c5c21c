"""The samples-per-insert rate limiter between rollout workers and learners (as Reverb's).

Each learning team has a target ratio ``spi`` = samples drawn per transition inserted, taken
from its learner's cadence (``batch_size * updates_per_round / update_every``: the ratio the
single-process trainer runs at), and a warm-up ``min_size`` of transitions inserted before it
samples at all.  After warm-up a team's sampling budget is ``spi * (inserted - min_size)``
and its *lag* is ``budget - sampled``:

* a learner may draw a batch of ``b`` while ``sampled + b <= budget + error_buffer``
  (learners wait for data);
* workers may insert while every team's ``lag <= error_buffer`` (workers wait for learners).

So ``sampled`` stays within ``error_buffer`` (plus one chunk or one batch) of the target in
both directions, whatever the number of workers.  With ``error_buffer >= b / 2`` one side can
always proceed, so the two never wait for each other.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field


@dataclass(frozen=True)
class TeamRate:
    """How fast one team's learner may sample against what the workers insert."""

    spi: float  # samples per inserted transition
    min_size: int  # transitions inserted before the first sample
    error_buffer: float  # samples the learner may be ahead or behind

    def __post_init__(self) -> None:
        if not self.spi > 0:
            raise ValueError(f"spi must be > 0, got {self.spi}")
        if self.min_size < 1:
            raise ValueError(f"min_size must be >= 1, got {self.min_size}")


@dataclass
class RateLimiter:
    """Holds inserts or samples back so each team keeps its samples per insert."""

    teams: Mapping[str, TeamRate]
    inserted: int = 0
    sampled: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for team in self.teams:
            self.sampled.setdefault(team, 0)

    def budget(self, team: str) -> float:
        """Samples ``team`` may have drawn by now: its ratio times the inserts after warm-up."""
        rate = self.teams[team]
        return rate.spi * (self.inserted - rate.min_size)

    def lag(self, team: str) -> float:
        """Samples the team is behind its ratio (negative: ahead)."""
        return self.budget(team) - self.sampled[team]

    def can_insert(self) -> bool:
        """Whether an insert keeps every team within its error buffer."""
        return all(
            self.inserted < rate.min_size or self.lag(team) <= rate.error_buffer
            for team, rate in self.teams.items()
        )

    def can_sample(self, team: str, batch: int) -> bool:
        """Whether ``team`` may draw a batch now (warmed up and within its budget)."""
        rate = self.teams[team]
        if self.inserted < rate.min_size:
            return False
        return self.sampled[team] + batch <= self.budget(team) + rate.error_buffer

    def record_insert(self, n: int) -> None:
        """Count ``n`` inserted transitions."""
        self.inserted += int(n)

    def record_sample(self, team: str, batch: int) -> None:
        """Count a batch ``team`` drew."""
        self.sampled[team] += int(batch)

    def ratio(self, team: str) -> float:
        """Samples drawn per transition inserted since warm-up (the held ratio)."""
        after = self.inserted - self.teams[team].min_size
        return self.sampled[team] / after if after > 0 else 0.0


def team_rates(run: object) -> dict[str, TeamRate]:
    """The rate of every team of a ``RunConfig`` that learns from the replay (on-policy
    teams learn from segments and hold no ratio)."""
    from agents.run_config import MADDPGTeam, MASACTeam, RunConfig

    assert isinstance(run, RunConfig)
    rates = {}
    for team in ("red", "blue"):
        tc = run.team(team)
        if not isinstance(tc, MADDPGTeam | MASACTeam):
            continue
        lc = tc.config
        spi = lc.batch_size * lc.updates_per_round / lc.update_every
        # Two learning rounds: the learner never runs more than that ahead of its data (a
        # burst of updates on a little data is what the single-process trainer never does),
        # and workers wait once the learner is that far behind the chunks already in.
        auto = 2.0 * lc.batch_size * lc.updates_per_round
        error = run.distributed.spi_error_buffer
        rates[team] = TeamRate(
            spi=spi,
            min_size=max(lc.warmup_steps, lc.batch_size),
            error_buffer=max(auto if error is None else error, lc.batch_size / 2),
        )
    return rates
