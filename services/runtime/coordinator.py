"""The run coordinator: starts, watches, scales and stops one distributed training run.

    coordinator = RunCoordinator(run_config, out_dir)
    result = coordinator.run()            # blocks until the episode budget is reached

It owns the run's actors: replay shards (``services.runtime.replay_actor``, for teams that
learn off-policy), one learner actor per learning team (``services.runtime.learner_actor``)
and the rollout workers (``services.runtime.rollout_worker``).  Its loop keeps one call in
flight on every worker and every learner and handles whichever finishes first:

* a worker's result: its episodes are numbered into the run's log (exactly once: an episode
  exists only when a worker's call returns it), its steps counted, its policy lag measured
  (the learner's latest version minus the version the worker acted with); an on-policy
  team's segment references are queued for its learner (``services.runtime.segment_queue``); then
  it gets its next call with the latest weight references;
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
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents.league import League
from agents.learner import TrainingDiverged
from agents.metrics import EpisodeLog, EpisodeRecord
from agents.rollout import TEAMS, EpisodeResult
from agents.run_config import RunConfig
from agents.run_loop import RunBook, RunResult
from agents.teams import check_league_run
from services.runtime.fleet import WorkerFleet, WorkerSlot
from services.runtime.messages import HostStatus, LearnerResult, RolloutResult
from services.runtime.rate_limit import team_rates
from services.runtime.ray_runtime import cluster_cpus, cluster_gpus, ensure_ray
from services.runtime.run_league import RunLeague
from services.runtime.segment_queue import SegmentQueue, SegmentRef
from services.runtime.shards import ReplayShards
from services.runtime.throughput import Throughput, lag_stats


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
    """One run on Ray: starts its workers, shards and learners, routes results, records."""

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
        self.rates = team_rates(run)  # off-policy teams: their samples-per-insert ratio
        self.segment_teams = run.teams_learning_from("segments")
        self.segments = SegmentQueue(self.segment_teams)
        self.learning = learning_teams(run)
        self.target_workers = self.dist.workers
        self.replay = ReplayShards(run, self.rates)
        self.learners: dict[str, Any] = {}
        self.learner_refs: dict[str, Any] = {}
        self.learner_pids: dict[str, int] = {}
        self.weights: dict[str, tuple[int, list[Any]]] = {}
        self.updates: dict[str, int] = {t: 0 for t in self.learning}
        # Seconds each learner spent waiting for samples and updating (is it starved?).
        self.learner_time: dict[str, dict[str, float]] = {}
        # Seconds workers spent stepping battles and in whole calls (the rest is waiting), and
        # of the stepping: inference, scripted teams, simulation; transfer after it.
        self.worker_time = {"step_s": 0.0, "call_s": 0.0}
        self.team_states: dict[str, dict[str, Any]] = {}  # of the last checkpoint
        self.want_state: set[str] = set()
        self.pending_states: dict[str, dict[str, Any]] | None = None
        self.handed: dict[str, int] = {}  # segments in each on-policy learner's call in flight
        self.lags: deque[int] = deque(maxlen=20_000)
        self.reported_at: list[float] = []  # wall clock each episode left its worker
        self.learner_placement: dict[str, dict[str, Any]] = {}  # the latest of each team
        self.meter = Throughput(self.out_dir, self.updates)
        self.spi_final: dict[str, dict[str, float]] = {}  # the ratio held, taken at the end
        self._stop_requested = False
        self._lock = threading.Lock()
        self.fleet = WorkerFleet(run, self.replay, self._lock)
        self.started = False
        self.finished = False
        # Blue as an opponent pool (agents.league): the book is here, each worker plays it.
        self.pool = RunLeague(run, self._lock) if run.league is not None else None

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
    def shards(self) -> list[Any]:
        """The replay shards' actor handles (none without an off-policy team)."""
        return self.replay.handles

    @property
    def throughput(self) -> list[dict[str, float]]:
        """The throughput rows so far."""
        return self.meter.rows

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
            self.target_workers = n
            self.events.append(f"scale to {n} workers at episode {self.log.episodes}")
        return n

    def stop(self, reason: str = "stopped") -> None:
        """Ask the loop to stop (safe from any thread); the run ends as after its budget."""
        with self._lock:
            self._stop_requested = True
            self.book.stop(reason)

    def shard_pids(self) -> list[int]:
        """The process of each replay shard (tests kill them)."""
        return self.replay.pids()

    def worker_pids(self) -> dict[int, int]:
        """Each active worker's process id (tests kill them)."""
        return self.fleet.pids()

    def status(self, resumed_at: int = 0) -> HostStatus:
        """The run's progress for observers (the run host's poll); ``resumed_at``: the
        episodes restored from a checkpoint, which only the host knows."""
        with self._lock:
            return HostStatus(
                episodes=self.log.episodes,
                target_episodes=self.run_config.episodes,
                env_steps=self.env_steps,
                workers=self._active_workers(),
                target_workers=self.target_workers,
                updates=dict(self.updates),
                win_rates=self.log.rates(),
                versions={t: v for t, (v, _) in self.weights.items()},
                policy_lag=dict(lag_stats(self.lags)),
                resumed_at=resumed_at,
                league=None if self.pool is None else self.pool.status(self.log.episodes),
            )

    def since(
        self, episodes: int, throughput: int, events: int, league: int = 0
    ) -> tuple[
        list[EpisodeRecord], list[float], list[dict[str, float]], list[str], list[dict[str, Any]]
    ]:
        """For observers: episode records past the given counts with the wall-clock time each
        left its worker (NaN for episodes restored from a checkpoint), throughput rows,
        events and league events (members joining and leaving)."""
        with self._lock:
            restored = len(self.log.history) - len(self.reported_at)
            return (
                self.log.history[episodes:],
                [math.nan] * max(0, restored - episodes)
                + self.reported_at[max(0, episodes - restored) :],
                self.throughput[throughput:],
                self.events[events:],
                self.league_events[league:],
            )

    # -- start -------------------------------------------------------------------------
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
        learners = self._spawn_learners(self.learning)
        workers = self.fleet.spawn(self.target_workers)
        self._adopt_learners(learners)
        self._adopt_workers(workers)
        self.started = True

    def _check_shard(self, k: int) -> None:
        """Replace shard ``k`` with an empty one if it died (idempotent: a live one answers)."""
        if self.replay.check(k):
            with self._lock:
                self.events.append(
                    f"replay shard {k} died at episode {self.log.episodes}; replaced by an "
                    "empty shard (its transitions are lost and it warms up again)"
                )

    def _learner_resources(self) -> tuple[float, str]:
        gpus = self.dist.learner_gpus
        if gpus is None:
            total = cluster_gpus()
            gpus = min(1.0, total / max(1, len(self.learning))) if total >= 1 else 0.0
        return gpus, ("cuda" if gpus > 0 else "cpu")

    def _start_learners(self, teams: list[str]) -> None:
        """Start learner actors for ``teams`` together (each imports torch: seconds in series)."""
        self._adopt_learners(self._spawn_learners(teams))

    def _spawn_learners(self, teams: list[str]) -> dict[str, Any]:
        import ray

        from services.runtime.learner_actor import LearnerActor

        gpus, device = self._learner_resources()
        cls = ray.remote(num_cpus=self.dist.learner_cpus, num_gpus=gpus)(LearnerActor)
        handles = {
            team: cls.remote(
                self.run_config.model_dump_json(),
                team,
                self.shards,
                state=self.team_states.get(team),
                version=self.weights[team][0] if team in self.weights else 0,
                device=device,
                threads=max(1, math.ceil(self.dist.learner_cpus)),
            )
            for team in teams
        }
        return handles

    def _adopt_learners(self, handles: dict[str, Any]) -> None:
        import ray

        where = ray.get([h.where.remote() for h in handles.values()], timeout=300)
        gpus, _ = self._learner_resources()
        for (team, handle), w in zip(handles.items(), where, strict=True):
            self.learner_pids[team] = w.pid
            self.learner_placement[team] = {
                "node_id": w.node_id,
                "gpus": gpus,
                "gpu_ids": w.gpu_ids,
                "device": w.device,
            }
            if w.note:
                with self._lock:
                    self.events.append(f"learner {team}: {w.note}")
            if w.published:
                with self._lock:
                    self.weights[team] = (w.version, w.published)
            self.learners[team] = handle
            self._call_learner(team)

    def _call_learner(self, team: str) -> None:
        """The learner's next call: updates from the replay, or an update on the queued
        segments (an idle on-policy learner is called only with segments or for its state)."""
        include = team in self.want_state
        if team in self.segment_teams:
            if not include and not self.segments.pending(team):
                return  # called again when a worker brings a segment
            taken = self.segments.take(team)
            self.handed[team] = len(taken)
            self.want_state.discard(team)
            self.learner_refs[team] = self.learners[team].learn_segments.remote(
                [(s.version, s.refs) for s in taken], self.env_steps, include
            )
            self._unpark_workers()
            return
        self.want_state.discard(team)
        self.learner_refs[team] = self.learners[team].train.remote(
            self.dist.updates_per_call, self.env_steps, include, self.shards
        )

    def _adopt_workers(self, started: list[tuple[int, Any]]) -> None:
        """Register spawned workers once they answer and give each its first call."""
        for slot in self.fleet.adopt(started):
            self._call_worker(slot)

    def _call_worker(self, slot: WorkerSlot) -> None:
        if self.segments.full(self._active_workers()):
            slot.parked = True  # the learners are behind: no segment beyond one per worker
            return
        slot.parked = False
        slot.ref = slot.handle.rollout.remote(
            dict(self.weights), self.env_steps, self.replay.of(slot.worker_id), self._league_arg()
        )

    def _league_arg(self) -> dict[str, Any] | None:
        """What a worker needs to play the pool (None: blue is not a pool)."""
        if self.pool is None:
            return None
        with self._lock:
            return self.pool.worker_arg()

    def _active_workers(self) -> int:
        return len(self.fleet.active())

    def _unpark_workers(self) -> None:
        for slot in list(self.fleet.slots.values()):
            if slot.parked and slot.ref is None and not slot.retiring and not self.log.full:
                self._call_worker(slot)

    def _apply_scaling(self) -> None:
        with self._lock:
            target = self.target_workers
        active = self.fleet.active()
        self._adopt_workers(self.fleet.spawn(max(0, target - len(active))))
        for slot in sorted(active, key=lambda w: -w.worker_id)[: max(0, len(active) - target)]:
            slot.retiring = True  # stopped when its call in flight returns
            if slot.ref is None:  # parked: nothing in flight, so it retires now
                self._retire(slot)

    # -- the loop ------------------------------------------------------------------------
    def run(self) -> DistributedResult:
        """Run to the episode budget or a stop, then finish; the run's result."""
        if not self.started:
            self.start()
        self.book.begin()
        try:
            while not self.log.full:
                with self._lock:
                    if self._stop_requested:
                        break
                self._apply_scaling()
                self._poll(timeout=0.5)
                self._maybe_checkpoint()
                self._maybe_report()
        finally:
            self._finish()
        return self.result()

    def _poll(self, timeout: float) -> None:
        import ray

        owners: dict[Any, tuple[str, Any]] = {}
        for slot in self.fleet.slots.values():
            if slot.ref is not None:
                owners[slot.ref] = ("worker", slot)
        for team, ref in self.learner_refs.items():
            owners[ref] = ("learner", team)
        if not owners:
            time.sleep(timeout)
            return
        # The first result to arrive, then every other one already there (never wait for all).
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
            with self._lock:
                self.fleet.remove(slot)
                self.events.append(
                    f"worker {slot.worker_id} died at episode {self.log.episodes} "
                    f"({type(exc).__name__}); lost its call in flight"
                )
            return  # _apply_scaling starts a replacement
        self._record(out)
        if out.replay_died and self.shards:
            self._check_shard(slot.worker_id % len(self.shards))
        for team, made in out.segments.items():
            for version, refs in made:
                self.segments.put(team, SegmentRef(slot.worker_id, int(version), refs))
            if team not in self.learner_refs and team in self.learners:
                self._call_learner(team)
        if slot.retiring:
            self._retire(slot)
        elif not self.log.full:
            self._call_worker(slot)

    def _retire(self, slot: WorkerSlot) -> None:
        self.fleet.retire(slot)
        with self._lock:
            self.events.append(f"worker {slot.worker_id} retired")

    def _record(self, out: RolloutResult) -> None:
        with self._lock:
            self.book.add_steps(out.steps)
            self.worker_time["step_s"] += out.step_s
            self.worker_time["call_s"] += out.call_s
            for part, seconds in out.seconds.items():
                self.worker_time[part] = self.worker_time.get(part, 0.0) + float(seconds)
            for team, version in out.versions.items():
                # On-policy teams: the lag that matters is at consumption (the learner's).
                if team in self.weights and team not in self.segment_teams:
                    self.lags.append(self.weights[team][0] - int(version))
            accepted = 0
            for ep in out.episodes:
                ep = ep if isinstance(ep, EpisodeResult) else EpisodeResult(**ep)
                if self.book.add_episode(ep) is not None:
                    accepted += 1
                    self.reported_at.append(out.reported_at)
                    if self.pool is not None:
                        self.pool.record(ep)
            self.fleet.count(out.worker, accepted)
        if self.pool is not None:
            self._follow_league(out.league_missing)
        if accepted and self.on_episode is not None:
            self.on_episode(self)

    def _follow_league(self, missing: list[str]) -> None:
        """Drop members a worker could not load; take a snapshot of red when one is due."""
        assert self.pool is not None
        with self._lock:
            episode = self.log.episodes
            published = self.weights.get("red", (0, []))[1]
        lines = self.pool.follow(missing, episode, published[0] if published else None)
        if lines:
            with self._lock:
                self.events.extend(lines)

    def _learner_done(self, team: str, ref: Any) -> None:
        import ray

        del self.learner_refs[team]
        try:
            out = ray.get(ref)
        except TrainingDiverged as exc:
            self.stop(f"diverged: {team} {exc}")
            return
        except ray.exceptions.RayActorError as exc:
            with self._lock:
                if team in self.segment_teams:  # the segments of its last call died with it
                    self.segments.record(team, 0, 0, self.handed.pop(team, 0))
                self.events.append(
                    f"learner {team} died at episode {self.log.episodes} "
                    f"({type(exc).__name__}); restarted from "
                    + ("the last checkpoint" if team in self.team_states else "scratch")
                )
            if self.pending_states is not None and team not in self.pending_states:
                self.want_state.add(team)
            self._start_learners([team])
            return
        with self._lock:
            self.updates[team] = out.updates
            if out.metrics:
                self.last_metrics[team] = dict(out.metrics)
            if out.version is not None and out.weights is not None:
                self.weights[team] = (out.version, out.weights)
            self.learner_time[team] = {"wait_s": out.wait_s, "update_s": out.update_s}
            if team in self.segment_teams:
                self._count_segments(team, out)
        for k in out.dead_shards:
            self._check_shard(k)
        if out.state is not None and self.pending_states is not None:
            self.pending_states[team] = out.state
        if not out.closed and not self._stop_requested:
            self._call_learner(team)

    def _count_segments(self, team: str, out: LearnerResult) -> None:
        """An on-policy learner's call: its consumption lags and what it used or dropped."""
        self.handed.pop(team, None)
        self.lags.extend(out.lags)
        self.segments.record(team, out.consumed, out.stale, out.lost)
        if out.stale or out.lost:
            self.events.append(
                f"learner {team} dropped {out.stale} stale and {out.lost} lost "
                f"segments at episode {self.log.episodes}"
            )

    # -- checkpoints -----------------------------------------------------------------------
    def _maybe_checkpoint(self) -> None:
        if self.out_dir is None:
            return
        if self.book.checkpoint_due() and self.pending_states is None:
            self.pending_states = {}
            self.want_state = set(self.learning)
            for team in self.segment_teams:  # an idle on-policy learner is asked now
                if team not in self.learner_refs and team in self.learners:
                    self._call_learner(team)
        if self.pending_states is not None and set(self.pending_states) >= set(self.learning):
            self.team_states = self.pending_states
            self.pending_states = None
            self.save_checkpoint()

    def _checkpoint_parts(self) -> tuple[dict[str, Any], dict[str, Any]]:
        extra: dict[str, Any] = {
            "distributed": json.dumps(
                {
                    **self.fleet.state(),
                    "versions": {t: v for t, (v, _) in self.weights.items()},
                }
            )
        }
        if self.pool is not None:
            extra["league"] = self.pool.book.state_dict()
        return {t: self.team_states.get(t) for t in TEAMS}, extra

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
        self.team_states = self.book.restore(payload)
        extra = json.loads(payload.get("distributed", "{}"))
        self.fleet.restore(extra)
        # Workers hold the initial weights; versions continue so that they take the resumed ones.
        self.weights = {t: (int(v), []) for t, v in extra.get("versions", {}).items()}
        if self.pool is not None and "league" in payload:
            self.pool.book.load_state_dict(payload["league"])
        self.events.append(f"resumed at episode {self.log.episodes}")
        self.updates = {
            t: int(s["updates"]) for t, s in self.team_states.items() if t in self.learning
        }

    # -- metrics ----------------------------------------------------------------------------
    def replay_stats(self) -> list[dict[str, Any]]:
        """Each replay shard's counters."""
        return self.replay.stats()

    def samples_per_insert(self) -> dict[str, dict[str, float]]:
        """Per team: the target ratio, the ratio held (samples / inserts after warm-up), lag."""
        return self.replay.samples_per_insert()

    def _maybe_report(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and not self.meter.due(now):
            return
        try:
            spi = self.samples_per_insert() if self.shards else {}
        except Exception:  # noqa: BLE001 - a shard shutting down: report without the ratio
            spi = {}
        with self._lock:
            row = self.meter.add(
                now,
                episodes=self.log.episodes,
                env_steps=self.env_steps,
                workers=self._active_workers(),
                updates=self.updates,
                lag=lag_stats(self.lags),
                spi=spi,
            )
        self.meter.write(row)
        self.book.add_throughput(row)

    # -- the end -----------------------------------------------------------------------------
    def _finish(self) -> None:
        import ray

        self._maybe_report(force=True)
        self.spi_final = self.samples_per_insert() if self.shards else {}
        self.replay.close()
        for slot in self.fleet.slots.values():
            slot.parked = False  # parked workers have nothing in flight and get no new call
        # Calls in flight return promptly now: inserts and samples are refused.
        for slot in list(self.fleet.slots.values()):
            if slot.ref is not None:
                ready, _ = ray.wait([slot.ref], timeout=60)
                if ready:
                    self._worker_done_final(slot, ready[0])
        states: dict[str, dict[str, Any]] = {}
        # Every learner's final state, also of one whose last call ended after a stop request
        # (it is not called again, so it has no call in flight here).
        for team in [t for t in self.learning if t in self.learners]:
            ref = self.learner_refs.get(team)
            try:
                if ref is not None:
                    out = ray.get(ref, timeout=60)
                    self.updates[team] = out.updates
                    if team in self.segment_teams:
                        self._count_segments(team, out)
                states[team] = ray.get(self.learners[team].state_dict.remote(), timeout=60)
            except (ray.exceptions.RayError, TrainingDiverged) as exc:
                self.events.append(f"learner {team} gave no final state ({type(exc).__name__})")
        self.learner_refs.clear()
        if states or not self.learning:
            self.team_states = {**self.team_states, **states}
        if self.out_dir is not None:
            self.save_checkpoint()
            self.book.finish(self.result())
        self.fleet.kill_all()
        for handle in self.learners.values():
            ray.kill(handle)
        self.replay.kill()
        with self._lock:
            self.finished = True

    def _worker_done_final(self, slot: WorkerSlot, ref: Any) -> None:
        import ray

        try:
            self._record(ray.get(ref))
        except ray.exceptions.RayActorError:
            pass  # it died with its last call: that call's episodes were never reported

    def result(self) -> RunResult:
        """The run's result: the run book's, with the distributed counters."""
        return self.book.result(
            self.updates,
            episodes_by_worker=dict(self.fleet.episodes_by_worker),
            worker_nodes=dict(self.fleet.nodes_seen),
            learner_placement={k: dict(v) for k, v in self.learner_placement.items()},
            policy_lag=lag_stats(self.lags),
            learner_time=dict(self.learner_time),
            worker_time=dict(self.worker_time),
            samples_per_insert=dict(self.spi_final),
            segments={t: dict(c) for t, c in self.segments.counts.items()},
        )
