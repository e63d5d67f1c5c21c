"""A run's replay shards as the coordinator holds them: started, replaced when dead, asked.

    shards = ReplayShards(run, rates)       # rates: agents' off-policy teams' ratios
    shards.start()                          # none when no team learns from a replay
    shards.of(worker_id)                    # where a worker sends its chunks
    shards.check(k)                         # a dead shard replaced by an empty one
    shards.samples_per_insert()             # the ratio each team's learners held

Each shard is a ``services.runtime.replay_actor.ReplayShard`` (a joint ring buffer behind
its share of the samples-per-insert rate limiter); a replaced one starts empty with a fresh
random stream (``generation``) and warms up again.
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

from agents.run_config import RunConfig
from envs import core
from services.runtime.rate_limit import TeamRate
from services.runtime.replay_actor import shard_rates


class ReplayShards:
    """The replay shards of one run, in worker order (worker ``w`` feeds shard ``w % n``)."""

    def __init__(self, run: RunConfig, rates: dict[str, TeamRate]) -> None:
        self.run = run
        self.rates = rates
        self.handles: list[Any] = []
        self.generations = [0] * run.distributed.replay_shards

    def start(self) -> None:
        """Start the configured shards; a run whose teams learn from no replay has none."""
        n = self.run.distributed.replay_shards if self.rates else 0
        self.handles = [self._make(k) for k in range(n)]

    def of(self, worker_id: int) -> Any:
        """The shard a worker sends its chunks to (None: the run has no replay)."""
        return self.handles[worker_id % len(self.handles)] if self.handles else None

    def _make(self, k: int) -> Any:
        import ray

        from services.runtime.replay_actor import ReplayShard

        n = self.run.distributed.replay_shards
        tb = core.tables(self.run.scenario)
        dims = {"n_agents": self.run.scenario.n_agents, "obs_dim": tb.obs_dim}
        dims["state_dim"] = tb.state_dim
        rp = self.run.replay
        return (
            ray.remote(num_cpus=0)(ReplayShard)
            .options(max_concurrency=1000)
            .remote(
                max(1, math.ceil(rp.capacity / n)),
                dims,
                shard_rates(self.rates, n),
                prioritized=rp.prioritized,
                alpha=rp.alpha,
                beta=rp.beta,
                seed=self.run.seed + 100 + k + 1000 * self.generations[k],
                teacher=self.run.teacher_actions,
            )
        )

    def check(self, k: int) -> bool:
        """Replace shard ``k`` with an empty one if it died (idempotent: a live one answers);
        True when it was replaced."""
        import ray

        try:
            ray.get(self.handles[k].stats.remote(), timeout=30)
            return False
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
            pass
        with contextlib.suppress(Exception):
            ray.kill(self.handles[k])  # one that only stopped answering must not come back
        self.generations[k] += 1
        self.handles[k] = self._make(k)
        return True

    def pids(self) -> list[int]:
        """The process of each shard (tests kill them)."""
        import ray

        return [w.pid for w in ray.get([s.where.remote() for s in self.handles])]

    def stats(self) -> list[dict[str, Any]]:
        """Each shard's counters (``ReplayShard.stats``)."""
        import ray

        return list(ray.get([s.stats.remote() for s in self.handles], timeout=30))

    def samples_per_insert(self) -> dict[str, dict[str, float]]:
        """Per team: the target ratio, the ratio held (samples / inserts after warm-up), lag."""
        stats = self.stats()
        out = {}
        per_shard = shard_rates(self.rates, len(stats))
        for team, rate in self.rates.items():
            sampled = sum(s["sampled"][team] for s in stats)
            after = sum(max(0, s["inserted"] - per_shard[team].min_size) for s in stats)
            out[team] = {
                "target": rate.spi,
                "held": sampled / after if after else 0.0,
                "sampled": float(sampled),
                "inserted": float(sum(s["inserted"] for s in stats)),
                "max_abs_lag": float(max(abs(s["lag"][team]) for s in stats)),
                "error_buffer": rate.error_buffer,
            }
        return out

    def close(self) -> None:
        """Refuse inserts and samples from now on: calls in flight return promptly."""
        import ray

        ray.get([s.close.remote() for s in self.handles], timeout=60)

    def kill(self) -> None:
        """Stop every shard's process."""
        import ray

        for shard in self.handles:
            ray.kill(shard)
