"""The coordinator's loop body: one call in flight on every worker and learner, and where
each finished call's result goes.

    router = CallRouter(parts, on_episode)
    router.poll(timeout=0.5)       # handle whichever calls finished, give each its next one
    router.apply_scaling()         # start or retire workers towards ``target_workers``

* a worker's result: its episodes into the run's log (``services.runtime.progress``), an
  on-policy team's segment references into its learner's queue
  (``services.runtime.segment_queue``), a dead replay shard replaced; then its next call with
  the latest weight references, unless it retires or the segment queue is full (then it is
  parked until a learner takes the queue);
* a learner's result: its weights and counters kept (``services.runtime.learner_set``), its
  metrics into the run book; then its next call;
* a death: a worker is replaced by the next scaling step (its call in flight is lost), a
  learner is restarted from the last checkpoint's state.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from agents.learner import TrainingDiverged
from agents.run_loop import RunBook
from services.runtime.fleet import WorkerFleet, WorkerSlot
from services.runtime.learner_set import LearnerSet
from services.runtime.messages import RolloutResult
from services.runtime.progress import RunProgress
from services.runtime.run_league import RunLeague
from services.runtime.segment_queue import SegmentQueue, SegmentRef
from services.runtime.shards import ReplayShards

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunParts:
    """What one distributed run is made of; ``lock`` guards what observers read."""

    book: RunBook
    replay: ReplayShards
    fleet: WorkerFleet
    learners: LearnerSet
    segments: SegmentQueue
    progress: RunProgress
    pool: RunLeague | None
    lock: threading.Lock


class CallRouter:
    """Keeps the run's calls going and routes what each returns (the coordinator's loop)."""

    def __init__(self, parts: RunParts, workers: int, on_episode: Callable[[], None]) -> None:
        self.p = parts
        self.target_workers = workers  # set from other threads by the coordinator's scale
        self.stop_requested = False
        self.on_episode = on_episode

    def stop(self, reason: str) -> None:
        """Ask the loop to stop (safe from any thread)."""
        with self.p.lock:
            self.stop_requested = True
            self.p.book.stop(reason)

    def _event(self, *lines: str) -> None:
        with self.p.lock:
            self.p.book.events.extend(lines)

    # -- calls ----------------------------------------------------------------------------
    def active_workers(self) -> int:
        """Workers not retiring."""
        return len(self.p.fleet.active())

    def start_learners(self, teams: list[str]) -> None:
        """Start learner actors for ``teams`` together and give each its first call."""
        self.adopt_learners(self.p.learners.spawn(teams, self.p.replay.handles))

    def adopt_learners(self, handles: dict[str, Any]) -> None:
        """Register spawned learners once they answer and give each its first call."""
        self._event(*self.p.learners.adopt(handles))
        for team in handles:
            self.call_learner(team)

    def call_learner(self, team: str) -> None:
        """The learner's next call; workers parked behind its queue go on if it took it."""
        if self.p.learners.call(team, self.p.book.env_steps, self.p.replay.handles):
            self._unpark_workers()

    def adopt_workers(self, started: list[tuple[int, Any]]) -> None:
        """Register spawned workers once they answer and give each its first call."""
        for slot in self.p.fleet.adopt(started):
            self._call_worker(slot)

    def _call_worker(self, slot: WorkerSlot) -> None:
        if self.p.segments.full(self.active_workers()):
            slot.parked = True  # the learners are behind: no segment beyond one per worker
            return
        slot.parked = False
        league = None
        if self.p.pool is not None:
            with self.p.lock:
                league = self.p.pool.worker_arg()
        slot.ref = slot.handle.rollout.remote(
            dict(self.p.learners.weights),
            self.p.book.env_steps,
            self.p.replay.of(slot.worker_id),
            league,
        )

    def _unpark_workers(self) -> None:
        for slot in list(self.p.fleet.slots.values()):
            if slot.parked and slot.ref is None and not slot.retiring and not self.p.book.log.full:
                self._call_worker(slot)

    def apply_scaling(self) -> None:
        """Start workers up to the target, or mark the newest ones to retire."""
        with self.p.lock:
            target = self.target_workers
        fleet = self.p.fleet
        active = fleet.active()
        self.adopt_workers(fleet.spawn(max(0, target - len(active))))
        for slot in sorted(active, key=lambda w: -w.worker_id)[: max(0, len(active) - target)]:
            slot.retiring = True  # stopped when its call in flight returns
            if slot.ref is None:  # parked: nothing in flight, so it retires now
                self._retire(slot)

    def _retire(self, slot: WorkerSlot) -> None:
        self.p.fleet.retire(slot)
        self._event(f"worker {slot.worker_id} retired")

    def check_shard(self, k: int) -> None:
        """Replace shard ``k`` with an empty one if it died (idempotent: a live one answers)."""
        if self.p.replay.check(k):
            self._event(
                f"replay shard {k} died at episode {self.p.book.log.episodes}; replaced by an "
                "empty shard (its transitions are lost and it warms up again)"
            )

    # -- results --------------------------------------------------------------------------
    def poll(self, timeout: float) -> None:
        """Handle the first call to finish within ``timeout`` and every other one already
        finished (never wait for all)."""
        import ray

        owners: dict[Any, tuple[str, Any]] = {}
        for slot in self.p.fleet.slots.values():
            if slot.ref is not None:
                owners[slot.ref] = ("worker", slot)
        for team, ref in self.p.learners.refs.items():
            owners[ref] = ("learner", team)
        if not owners:
            time.sleep(timeout)
            return
        ready, rest = ray.wait(list(owners), num_returns=1, timeout=timeout)
        if ready and rest:
            more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
            ready += more
        for ref in ready:
            kind, who = owners[ref]
            if kind == "worker":
                self._worker_done(who, ref)
            else:
                self._learner_done(who, ref)

    def _worker_done(self, slot: WorkerSlot, ref: Any) -> None:
        import ray

        slot.ref = None
        try:
            out = ray.get(ref)
        except ray.exceptions.RayActorError as exc:
            with self.p.lock:
                self.p.fleet.remove(slot)
            logger.warning("run %s: worker %d died: %r", self.p.book.run.name, slot.worker_id, exc)
            self._event(
                f"worker {slot.worker_id} died at episode {self.p.book.log.episodes} "
                f"({type(exc).__name__}); lost its call in flight"
            )
            return  # apply_scaling starts a replacement
        self.record(out)
        shards = self.p.replay.handles
        if out.replay_died and shards:
            self.check_shard(slot.worker_id % len(shards))
        for team, made in out.segments.items():
            for version, refs in made:
                self.p.segments.put(team, SegmentRef(slot.worker_id, int(version), refs))
            if team in self.p.learners.idle():
                self.call_learner(team)
        if slot.retiring:
            self._retire(slot)
        elif not self.p.book.log.full:
            self._call_worker(slot)

    def record(self, out: RolloutResult) -> None:
        """A worker's result into the run's progress; the pool follows it."""
        accepted = self.p.progress.record(out)
        if self.p.pool is not None:
            self._follow_league(out.league_missing)
        if accepted:
            self.on_episode()

    def _follow_league(self, missing: list[str]) -> None:
        """Drop members a worker could not load; take a snapshot of red when one is due."""
        assert self.p.pool is not None
        with self.p.lock:
            episode = self.p.book.log.episodes
            published = self.p.learners.weights.get("red", (0, []))[1]
        lines = self.p.pool.follow(missing, episode, published[0] if published else None)
        if lines:
            self._event(*lines)

    def _learner_done(self, team: str, ref: Any) -> None:
        import ray

        try:
            out = self.p.learners.result(team, ref)
        except TrainingDiverged as exc:
            self.stop(f"diverged: {team} {exc}")
            return
        except ray.exceptions.RayActorError as exc:
            logger.warning("run %s: learner %s died: %r", self.p.book.run.name, team, exc)
            with self.p.lock:
                self.p.book.events.append(self.p.learners.died(team, exc, self.p.book.log.episodes))
            self.start_learners([team])
            return
        with self.p.lock:
            if out.metrics:
                self.p.book.last_metrics[team] = dict(out.metrics)
            if team in self.p.learners.segment_teams:
                self.p.progress.segments_used(team, out)
        for k in out.dead_shards:
            self.check_shard(k)
        if not out.closed and not self.stop_requested:
            self.call_learner(team)

    def drain_workers(self) -> None:
        """At the end: every worker's call in flight, its episodes counted (a worker that
        died with it never reported them)."""
        import ray

        fleet = self.p.fleet
        for slot in fleet.slots.values():
            slot.parked = False  # parked workers have nothing in flight and get no new call
        for slot in list(fleet.slots.values()):
            if slot.ref is None:
                continue
            ready, _ = ray.wait([slot.ref], timeout=60)
            if not ready:
                continue
            try:
                self.record(ray.get(ready[0]))
            except ray.exceptions.RayActorError as exc:
                logger.info(
                    "run %s: worker %d died with its last call: %r",
                    self.p.book.run.name,
                    slot.worker_id,
                    exc,
                )
