"""The shared replay: one or more Ray actors, each a joint ring buffer behind a rate limiter.

Workers call ``insert(chunk)`` with hundreds of joint transitions at once; learners call
``sample(team, batch_size)``.  Both are coroutines of an async actor: a call that the rate
limiter holds back waits on a condition without blocking the actor, so inserts, samples and
status queries of other callers go on.  ``close()`` releases every waiter (the run is over).

With several shards each worker writes to one shard (``worker_id % shards``) and a learner
draws each batch from whichever shard answers first, so shards add intake and sampling in
parallel; each shard holds the ratio on its own.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from agents.replay import ReplayBuffer
from services.runtime.messages import Placement
from services.runtime.rate_limit import RateLimiter, TeamRate


class ReplayShard:
    """One shard of the shared replay on Ray: inserts from workers, samples for learners."""

    def __init__(
        self,
        capacity: int,
        dims: Mapping[str, int],
        rates: Mapping[str, TeamRate],
        *,
        prioritized: bool = False,
        alpha: float = 0.6,
        beta: float = 0.4,
        seed: int = 0,
        teacher: bool = False,
    ) -> None:
        self.buffer = ReplayBuffer(
            capacity,
            dims["n_agents"],
            dims["obs_dim"],
            dims["state_dim"],
            prioritized=prioritized,
            alpha=alpha,
            beta=beta,
            seed=seed,
            teacher=teacher,
        )
        self.limiter = RateLimiter(dict(rates))
        self.closed = False
        self._changed: asyncio.Condition | None = None
        self.insert_wait_s = 0.0
        self.sample_wait_s = 0.0
        self.inserts = 0

    def _condition(self) -> asyncio.Condition:
        # Made on first use, inside the actor's event loop.
        if self._changed is None:
            self._changed = asyncio.Condition()
        return self._changed

    async def insert(self, chunk: Mapping[str, np.ndarray]) -> bool:
        """Add a chunk once the learners have kept up; False when the replay is closed."""
        cond = self._condition()
        async with cond:
            t0 = time.perf_counter()
            await cond.wait_for(lambda: self.closed or self.limiter.can_insert())
            self.insert_wait_s += time.perf_counter() - t0
            if self.closed:
                return False
            self.buffer.add(chunk)
            self.limiter.record_insert(len(chunk["obs"]))
            self.inserts += 1
            cond.notify_all()
        return True

    async def sample(self, team: str, batch_size: int) -> dict[str, np.ndarray] | None:
        """A batch for ``team`` once its ratio allows; None when the replay is closed."""
        if team not in self.limiter.teams:
            raise ValueError(f"team must be one of {sorted(self.limiter.teams)}, got {team!r}")
        cond = self._condition()
        async with cond:
            t0 = time.perf_counter()
            await cond.wait_for(lambda: self.closed or self.limiter.can_sample(team, batch_size))
            self.sample_wait_s += time.perf_counter() - t0
            if self.closed:
                return None
            batch = self.buffer.sample(batch_size)
            self.limiter.record_sample(team, batch_size)
            cond.notify_all()
        return batch

    def where(self) -> Placement:
        """The node and process this shard runs in."""
        import os

        import ray

        return Placement(ray.get_runtime_context().get_node_id(), os.getpid())

    def update_priorities(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """New priorities for sampled transitions (prioritized replay)."""
        self.buffer.update_priorities(indices, priorities)

    async def close(self) -> None:
        """Refuse inserts and samples from now on and wake every waiting call."""
        cond = self._condition()
        async with cond:
            self.closed = True
            cond.notify_all()

    def stats(self) -> dict[str, Any]:
        """The shard's counters: size, inserted, sampled and lag per team."""
        lim = self.limiter
        return {
            "size": len(self.buffer),
            "inserted": lim.inserted,
            "inserts": self.inserts,
            "sampled": dict(lim.sampled),
            "lag": {t: lim.lag(t) for t in lim.teams},
            "ratio": {t: lim.ratio(t) for t in lim.teams},
            "insert_wait_s": self.insert_wait_s,
            "sample_wait_s": self.sample_wait_s,
        }

    def state_dict(self) -> dict[str, np.ndarray]:
        """The buffer's arrays, for a checkpoint."""
        return self.buffer.state_dict()

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore the buffer from its arrays."""
        self.buffer.load_state_dict(state)


def shard_rates(rates: Mapping[str, TeamRate], shards: int) -> dict[str, TeamRate]:
    """Each shard's rates: the warm-up is split between the shards (at least one batch each)."""
    return {
        t: TeamRate(r.spi, max(math.ceil(r.min_size / shards), 1), r.error_buffer)
        for t, r in rates.items()
    }
