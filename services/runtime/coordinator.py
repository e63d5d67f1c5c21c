"""The run coordinator: starts, watches, scales and stops one distributed training run.

    coordinator = RunCoordinator(run_config, out_dir)
    result = coordinator.run()            # blocks until the episode budget is reached

It owns the run's actors: replay shards (``services.runtime.replay_actor``, for teams that
learn off-policy), one learner actor per learning team (``services.runtime.learner_actor``)
and the rollout workers (``services.runtime.rollout_worker``), held by its parts: the replay
shards (``shards``), the worker fleet (``fleet``), the learner set (``learner_set``), the run's
progress (``progress``: the episode log, counters, lags, throughput) and the router
(``router``), the loop's body, which keeps one call in flight on every worker and every
learner and handles whichever finishes first:

* a worker's result: its episodes are numbered into the run's log (exactly once: an episode
  exists only when a worker's call returns it), its steps counted, its policy lag measured
  (the learner's latest version minus the version the worker acted with); an on-policy
  team's segment references are queued for its learner (``services.runtime.segment_queue``);
  then it gets its next call with the latest weight references;
* a learner's result: a new weight version to hand to the workers, the learner's metrics, and
  when a checkpoint is due the learner's full state.

Off-policy learners sample the replay, whose samples-per-insert ratio is held by the replay
shards' rate limiters, so the results do not depend on the number of workers.  On-policy
learners consume each queued segment once (stale ones, beyond ``max_policy_lag``, dropped),
and a worker waits while its team's queue already holds a segment per worker.  What a run
does around its learners (the episode log, checkpoints, resume, figures, the result) is the
run loop's (``agents.run_loop.RunBook``), shared with the single-process trainer.

``scale(n)`` changes the number of workers while the run goes: new workers start at once; a
retiring worker finishes its call (its episodes count) and is then stopped.  A worker that
dies is replaced (lost: its in-flight call, i.e. at most one chunk or segment and its
unfinished battles, and its segments not yet consumed); a learner that dies is restarted
from the last checkpoint (lost: its updates since then).  Everything is checkpointed on a
schedule and a run resumes from its folder's latest checkpoint.  See ``docs/distributed.md``.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents.league import League
from agents.metrics import EpisodeLog, EpisodeRecord
from agents.rollout import TEAMS
from agents.run_config import RunConfig
from agents.run_loop import RunBook, RunResult
from agents.teams import check_league_run
from services.runtime.fleet import WorkerFleet
from services.runtime.learner_set import LearnerSet
from services.runtime.messages import HostStatus
from services.runtime.progress import RunProgress
from services.runtime.rate_limit import team_rates
from services.runtime.ray_runtime import cluster_cpus, ensure_ray
from services.runtime.router import CallRouter, RunParts
from services.runtime.run_league import RunLeague
from services.runtime.segment_queue import SegmentQueue
from services.runtime.shards import ReplayShards
from services.runtime.throughput import lag_stats

logger = logging.getLogger(__name__)


def learning_teams(run: RunConfig) -> list[str]:
    """The teams with a learner actor: off-policy and on-policy ones, red first."""
    on = set(run.teams_learning_from("replay")) | set(run.teams_learning_from("segments"))
    return [t for t in TEAMS if t in on]


def learner_cpus_needed(run: RunConfig) -> float:
    """Ray CPUs a run's learner actors reserve (one per learning team)."""
    return len(learning_teams(run)) * run.distributed.learner_cpus


def placeable_workers(run: RunConfig, cpus: float) -> int:
    """Rollout workers that fit in ``cpus`` Ray CPUs beside the run's learners."""
    free = cpus - learner_cpus_needed(run)
    return max(0, int(math.floor(free / run.distributed.worker_cpus + 1e-9)))


def cpus_needed(run: RunConfig, workers: int | None = None) -> float:
    """Ray CPUs a run reserves with ``workers`` rollout workers (default: its configured ones)."""
    n = run.distributed.workers if workers is None else workers
    return learner_cpus_needed(run) + n * run.distributed.worker_cpus


DistributedResult = RunResult  # the one result type of a run (agents.run_loop)


class RunCoordinator:
    """One run on Ray: starts its workers, shards and learners, runs the loop, checkpoints."""

    def __init__(
        self,
        run: RunConfig,
        out_dir: str | Path | None = None,
        *,
        on_episode: Callable[[RunCoordinator], None] | None = None,
    ) -> None:
        self.run_config = run
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.on_episode = on_episode
        self.dist = run.distributed
        self.book = RunBook(run, self.out_dir)
        self.learning = learning_teams(run)
        self.segment_teams = run.teams_learning_from("segments")
        self.segments = SegmentQueue(self.segment_teams)
        self._lock = threading.Lock()
        # off-policy teams: a replay whose samples-per-insert ratio the shards hold
        self.replay = ReplayShards(run, team_rates(run))
        self.learners = LearnerSet(run, self.learning, self.segments, self._lock)
        self.fleet = WorkerFleet(run, self.replay, self._lock)
        # Blue as an opponent pool (agents.league): the book is here, each worker plays it.
        self.pool = RunLeague(run, self._lock) if run.league is not None else None
        self.progress = RunProgress(self.book, self.fleet, self.learners, self.pool, self._lock)
        parts = RunParts(
            self.book,
            self.replay,
            self.fleet,
            self.learners,
            self.segments,
            self.progress,
            self.pool,
            self._lock,
        )
        self.router = CallRouter(parts, self.dist.workers, self._episode_done)
        self.spi_final: dict[str, dict[str, float]] = {}  # the ratio held, taken at the end
        self.started = False
        self.finished = False

    def _episode_done(self) -> None:
        if self.on_episode is not None:
            self.on_episode(self)

    # -- what the run loop keeps (agents.run_loop.RunBook) -----------------------------
    @property
    def log(self) -> EpisodeLog:
        """The run's episode log (the run book's)."""
        return self.book.log

    @property
    def env_steps(self) -> int:
        """Environment steps the run has taken."""
        return self.book.env_steps

    @property
    def last_metrics(self) -> dict[str, dict[str, float]]:
        """Each learner's latest training metrics."""
        return self.book.last_metrics

    @property
    def events(self) -> list[str]:
        """The run's events as lines (starts, deaths, scaling, league changes)."""
        return self.book.events

    @property
    def stopped_reason(self) -> str | None:
        """Why the run stopped early (None while it goes or when it ran its budget)."""
        return self.book.stopped_reason

    # -- what its parts keep --------------------------------------------------------------
    @property
    def target_workers(self) -> int:
        """The number of rollout workers the run scales to."""
        return self.router.target_workers

    @property
    def updates(self) -> dict[str, int]:
        """Each learning team's updates so far."""
        return self.learners.updates

    @property
    def learner_pids(self) -> dict[str, int]:
        """The process of each team's learner (tests kill them)."""
        return self.learners.pids

    @property
    def shards(self) -> list[Any]:
        """The replay shards' actor handles (none without an off-policy team)."""
        return self.replay.handles

    @property
    def throughput(self) -> list[dict[str, float]]:
        """The throughput rows so far."""
        return self.progress.meter.rows

    @property
    def league(self) -> League | None:
        """Blue's opponent pool (None when blue is not a league)."""
        return None if self.pool is None else self.pool.book

    @property
    def league_events(self) -> list[dict[str, Any]]:
        """The pool's joins and leaves so far."""
        return [] if self.pool is None else self.pool.events

    # -- control (safe to call from other threads) --------------------------------------
    def max_workers(self) -> int:
        """Workers the cluster can place beside this run's learners."""
        return placeable_workers(self.run_config, cluster_cpus())

    def scale(self, n: int) -> int:
        """Set the number of rollout workers; refused beyond what the cluster can place."""
        most = self.max_workers()
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= max(most, 1):
            raise ValueError(
                f"workers must be between 1 and {most} (the cluster's {cluster_cpus():g} CPUs "
                f"at {self.dist.worker_cpus:g} per worker beside the learners), got {n!r}"
            )
        with self._lock:
            self.router.target_workers = n
            self.events.append(f"scale to {n} workers at episode {self.log.episodes}")
        return n

    def stop(self, reason: str = "stopped") -> None:
        """Ask the loop to stop (safe from any thread); the run ends as after its budget."""
        self.router.stop(reason)

    def shard_pids(self) -> list[int]:
        """The process of each replay shard (tests kill them)."""
        return self.replay.pids()

    def worker_pids(self) -> dict[int, int]:
        """Each active worker's process id (tests kill them)."""
        return self.fleet.pids()

    def status(self, resumed_at: int = 0) -> HostStatus:
        """The run's progress for observers (``RunProgress.status``)."""
        workers = self.router.active_workers()
        return self.progress.status(workers, self.target_workers, resumed_at)

    def since(
        self, episodes: int, throughput: int, events: int, league: int = 0
    ) -> tuple[
        list[EpisodeRecord], list[float], list[dict[str, float]], list[str], list[dict[str, Any]]
    ]:
        """For observers: what arrived past the given counts (``RunProgress.since``)."""
        return self.progress.since(episodes, throughput, events, league)

    # -- start and the loop ---------------------------------------------------------------
    def start(self) -> None:
        """Start the replay shards, learners and workers (refused beyond the cluster)."""
        check_league_run(self.run_config)  # unfit frozen members: refused before any actor
        ensure_ray()
        most = self.max_workers()
        if self.target_workers > most:
            raise ValueError(
                f"workers must be between 1 and {most} on this cluster "
                f"({cluster_cpus():g} CPUs, {self.dist.worker_cpus:g} per worker), "
                f"got {self.target_workers}"
            )
        self.replay.start()  # a replay only for teams that learn from one
        # Learners and workers import torch in parallel processes: spawn all, then wait.
        learners = self.learners.spawn(self.learning, self.shards)
        workers = self.fleet.spawn(self.target_workers)
        self.router.adopt_learners(learners)
        self.router.adopt_workers(workers)
        self.started = True

    def run(self) -> DistributedResult:
        """Run to the episode budget or a stop, then finish; the run's result."""
        if not self.started:
            self.start()
        self.book.begin()
        try:
            while not self.log.full:
                with self._lock:
                    if self.router.stop_requested:
                        break
                self.router.apply_scaling()
                self.router.poll(timeout=0.5)
                self._maybe_checkpoint()
                self._maybe_report()
        finally:
            self._finish()
        return self.result()

    # -- checkpoints -----------------------------------------------------------------------
    def _maybe_checkpoint(self) -> None:
        if self.out_dir is None:
            return
        if self.book.checkpoint_due():
            for team in self.learners.ask_states():  # an idle on-policy learner is asked now
                self.router.call_learner(team)
        if self.learners.take_states():
            self.save_checkpoint()

    def _checkpoint_parts(self) -> tuple[dict[str, Any], dict[str, Any]]:
        ours = {**self.fleet.state(), "versions": self.learners.versions()}
        extra: dict[str, Any] = {"distributed": json.dumps(ours)}
        if self.pool is not None:
            extra["league"] = self.pool.book.state_dict()
        return {t: self.learners.states.get(t) for t in TEAMS}, extra

    def checkpoint_payload(self) -> dict[str, Any]:
        """What a checkpoint of the run now would hold."""
        with self._lock:
            return self.book.payload(*self._checkpoint_parts())

    def save_checkpoint(self) -> Path:
        """Write a checkpoint of the learners' last collected states; its path."""
        with self._lock:
            teams, extra = self._checkpoint_parts()
            return self.book.save(teams, extra)

    def restore(self, payload: dict[str, Any]) -> None:
        """Continue a run from one of its checkpoints (before ``run``).

        Learners resume their exact state; the workers start fresh battles (worker ids, and so
        their random streams, continue from where the run left off).
        """
        states = self.book.restore(payload)
        extra = json.loads(payload.get("distributed", "{}"))
        self.fleet.restore(extra)
        self.learners.restore(states, extra.get("versions", {}))
        if self.pool is not None and "league" in payload:
            self.pool.book.load_state_dict(payload["league"])
        self.events.append(f"resumed at episode {self.log.episodes}")

    # -- metrics and the end ------------------------------------------------------------------
    def _maybe_report(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and not self.progress.meter.due(now):
            return
        try:
            spi = self.replay.samples_per_insert() if self.shards else {}
        except Exception as exc:  # noqa: BLE001 - a shard shutting down: report without it
            logger.info("run %s: no samples-per-insert ratio: %r", self.run_config.name, exc)
            spi = {}
        self.progress.report(now, self.router.active_workers(), spi)

    def _finish(self) -> None:
        self._maybe_report(force=True)
        self.spi_final = self.replay.samples_per_insert() if self.shards else {}
        self.replay.close()
        self.router.drain_workers()  # calls in flight return promptly: the replay is closed
        lines, last = self.learners.final_states()
        with self._lock:
            self.events.extend(lines)
            for out in last:
                self.progress.segments_used(out.team, out)
        if self.out_dir is not None:
            self.save_checkpoint()
            self.book.finish(self.result())
        self.fleet.kill_all()
        self.learners.kill()
        self.replay.kill()
        with self._lock:
            self.finished = True

    def result(self) -> RunResult:
        """The run's result: the run book's, with the distributed counters."""
        return self.book.result(
            self.updates,
            episodes_by_worker=dict(self.fleet.episodes_by_worker),
            worker_nodes=dict(self.fleet.nodes_seen),
            learner_placement={k: dict(v) for k, v in self.learners.placement.items()},
            policy_lag=lag_stats(self.progress.lags),
            learner_time=dict(self.learners.time),
            worker_time=dict(self.progress.worker_time),
            samples_per_insert=dict(self.spi_final),
            segments={t: dict(c) for t, c in self.segments.counts.items()},
        )
