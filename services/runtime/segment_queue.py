"""The on-policy teams' segments between the rollout workers and the learners.

Rollout workers put each finished trajectory segment into the Ray object store and return
its reference with the weight version that collected it.  The coordinator queues the
references per team (``SegmentQueue``) and hands a learner everything queued whenever it
has no call in flight; the learner fetches the segments itself (no segment data passes
through the coordinator), drops those whose policy lag exceeds its ``max_policy_lag`` and
runs one update on the rest.

Back-pressure instead of waste: while a team's queue holds a segment for every active
worker, a worker that returns is not given its next call (it is *parked*) until the learner
takes the queue.  The learner is then busy on a full batch and no worker runs ahead of it
by more than one segment, so segments are consumed with a policy lag of about one version
and are dropped only after a learner restart or a burst.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class SegmentRef:
    """A segment in the object store: the worker that made it, the weight version that acted
    and the reference (inside a list, so that Ray passes it on without fetching it)."""

    worker: int
    version: int
    refs: list[Any]


@dataclass
class SegmentQueue:
    """Queued segment references per on-policy team, and how many of each team's segments
    were made, consumed by its learner, dropped as stale or lost with a dead worker (the rest
    is still queued: ``made == consumed + stale + lost + pending``)."""

    teams: list[str]
    queued: dict[str, deque[SegmentRef]] = field(default_factory=dict)
    counts: dict[str, dict[str, int]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for team in self.teams:
            self.queued.setdefault(team, deque())
            self.counts.setdefault(team, {"made": 0, "consumed": 0, "stale": 0, "lost": 0})

    def put(self, team: str, segment: SegmentRef) -> None:
        """Queue a segment a worker made for ``team``'s learner."""
        self.queued[team].append(segment)
        self.counts[team]["made"] += 1

    def take(self, team: str) -> list[SegmentRef]:
        """Everything queued for ``team``, oldest first; the queue is left empty."""
        out = list(self.queued[team])
        self.queued[team].clear()
        return out

    def pending(self, team: str) -> int:
        """Segments queued for ``team`` and not yet handed to its learner."""
        return len(self.queued[team])

    def full(self, workers: int) -> bool:
        """Some team holds a queued segment for every active worker: park the next worker."""
        return any(len(q) >= max(1, workers) for q in self.queued.values())

    def record(self, team: str, consumed: int, stale: int, lost: int) -> None:
        """Count what ``team``'s learner used, dropped as stale and lost."""
        c = self.counts[team]
        c["consumed"] += consumed
        c["stale"] += stale
        c["lost"] += lost
