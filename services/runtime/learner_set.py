"""The run's learner actors: one per learning team, started, called, restarted, collected.

    learners = LearnerSet(run, segment_queue)
    learners.adopt(learners.spawn(["red"], shards))   # where each runs, its restored weights
    learners.call("red", env_steps, shards)           # its next call (True: took segments)
    out = learners.result("red", ref)                 # the call's reply, its counters kept

It keeps what the coordinator hands on from the learners: the latest weight version of each
team (the workers act with it), updates, where each learner runs and how its time
went.  It also holds the checkpoint exchange: a checkpoint asks every learner for its state
with its next call (``ask_states``), the states arrive one reply at a time, and the set is
complete when every team's is in (``take_states``).  The last complete set is what a learner
that dies restarts from, and what the run's checkpoint holds.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any

from agents.learner import TrainingDiverged
from agents.run_config import RunConfig
from services.runtime.messages import LearnerResult
from services.runtime.ray_runtime import cluster_gpus
from services.runtime.segment_queue import SegmentQueue

logger = logging.getLogger(__name__)


class LearnerSet:
    """The learner actors of one run and what their replies leave behind."""

    def __init__(
        self, run: RunConfig, teams: list[str], segments: SegmentQueue, lock: threading.Lock
    ) -> None:
        self.run_config = run
        self._lock = lock  # the coordinator's: observers read the counters from other threads
        self.dist = run.distributed
        self.teams = teams
        self.segment_teams = run.teams_learning_from("segments")
        self.segments = segments
        self.handles: dict[str, Any] = {}
        self.refs: dict[str, Any] = {}  # each team's call in flight
        self.pids: dict[str, int] = {}
        self.placement: dict[str, dict[str, Any]] = {}  # the latest of each team
        self.weights: dict[str, tuple[int, list[Any]]] = {}  # version, [ObjectRef]
        self.updates: dict[str, int] = {t: 0 for t in teams}
        # Seconds each learner spent waiting for samples and updating (is it starved?).
        self.time: dict[str, dict[str, float]] = {}
        self.handed: dict[str, int] = {}  # segments in each on-policy learner's call in flight
        self.states: dict[str, dict[str, Any]] = {}  # of the last checkpoint
        self.want_state: set[str] = set()
        self.pending: dict[str, dict[str, Any]] | None = None  # states of a checkpoint coming

    def versions(self) -> dict[str, int]:
        """Each team's latest weight version."""
        return {t: v for t, (v, _) in self.weights.items()}

    # -- actors ---------------------------------------------------------------------------
    def resources(self) -> tuple[float, str]:
        """GPUs per learner and its device: as configured, else a share of the cluster's."""
        gpus = self.dist.learner_gpus
        if gpus is None:
            total = cluster_gpus()
            gpus = min(1.0, total / max(1, len(self.teams))) if total >= 1 else 0.0
        return gpus, ("cuda" if gpus > 0 else "cpu")

    def spawn(self, teams: list[str], shards: list[Any]) -> dict[str, Any]:
        """Start learner actors for ``teams`` (not waited for: each imports torch), each from
        the last checkpoint's state where there is one."""
        import ray

        from services.runtime.learner_actor import LearnerActor

        gpus, device = self.resources()
        cls = ray.remote(num_cpus=self.dist.learner_cpus, num_gpus=gpus)(LearnerActor)
        return {
            team: cls.remote(
                self.run_config.model_dump_json(),
                team,
                shards,
                state=self.states.get(team),
                version=self.weights[team][0] if team in self.weights else 0,
                device=device,
                threads=max(1, math.ceil(self.dist.learner_cpus)),
            )
            for team in teams
        }

    def adopt(self, handles: dict[str, Any]) -> list[str]:
        """Register spawned learners once they answer; the notes they give, as event lines."""
        import ray

        where = ray.get([h.where.remote() for h in handles.values()], timeout=300)
        gpus, _ = self.resources()
        notes = []
        for (team, handle), w in zip(handles.items(), where, strict=True):
            self.pids[team] = w.pid
            self.placement[team] = {
                "node_id": w.node_id,
                "gpus": gpus,
                "gpu_ids": w.gpu_ids,
                "device": w.device,
            }
            if w.note:
                notes.append(f"learner {team}: {w.note}")
            if w.published:
                self.weights[team] = (w.version, w.published)
            self.handles[team] = handle
        return notes

    def kill(self) -> None:
        """Stop every learner actor."""
        import ray

        for handle in self.handles.values():
            ray.kill(handle)

    # -- calls ----------------------------------------------------------------------------
    def call(self, team: str, env_steps: int, shards: list[Any]) -> bool:
        """The learner's next call: updates from the replay, or an update on the queued
        segments (an idle on-policy learner is called only with segments or for its state).
        True when it took queued segments (workers parked behind them may go on)."""
        include = team in self.want_state
        if team in self.segment_teams:
            if not include and not self.segments.pending(team):
                return False  # called again when a worker brings a segment
            taken = self.segments.take(team)
            self.handed[team] = len(taken)
            self.want_state.discard(team)
            self.refs[team] = self.handles[team].learn_segments.remote(
                [(s.version, s.refs) for s in taken], env_steps, include
            )
            return True
        self.want_state.discard(team)
        self.refs[team] = self.handles[team].train.remote(
            self.dist.updates_per_call, env_steps, include, shards
        )
        return False

    def idle(self) -> list[str]:
        """On-policy teams whose learner has no call in flight."""
        return [t for t in self.segment_teams if t not in self.refs and t in self.handles]

    def result(self, team: str, ref: Any) -> LearnerResult:
        """The reply of ``team``'s call ``ref``, its counters, weights and state kept (its
        metrics are the run book's: the caller's).

        Raises what the call raised: ``TrainingDiverged``, or Ray's ``RayActorError`` when the
        actor died (then ``died`` says what was lost)."""
        import ray

        del self.refs[team]
        out: LearnerResult = ray.get(ref)
        with self._lock:
            self.updates[team] = out.updates
            if out.version is not None and out.weights is not None:
                self.weights[team] = (out.version, out.weights)
            self.time[team] = {"wait_s": out.wait_s, "update_s": out.update_s}
            if team in self.segment_teams:
                self._count_segments(team, out)
        if out.state is not None and self.pending is not None:
            self.pending[team] = out.state
        return out

    def _count_segments(self, team: str, out: LearnerResult) -> None:
        """An on-policy learner's reply: what it used or dropped of the segments handed."""
        self.handed.pop(team, None)
        self.segments.record(team, out.consumed, out.stale, out.lost)

    def died(self, team: str, exc: Exception, episode: int) -> str:
        """Account for ``team``'s learner dying with its call; the event line saying so."""
        if team in self.segment_teams:  # the segments of its last call died with it
            self.segments.record(team, 0, 0, self.handed.pop(team, 0))
        if self.pending is not None and team not in self.pending:
            self.want_state.add(team)  # its restart is asked for the checkpoint coming
        return (
            f"learner {team} died at episode {episode} ({type(exc).__name__}); restarted from "
            + ("the last checkpoint" if team in self.states else "scratch")
        )

    # -- the checkpoint exchange ------------------------------------------------------------
    def ask_states(self) -> list[str]:
        """Ask every learner for its state with its next call (unless a checkpoint's states
        are already coming); the idle on-policy teams, to be called now."""
        if self.pending is not None:
            return []
        self.pending = {}
        self.want_state = set(self.teams)
        return self.idle()

    def take_states(self) -> bool:
        """Whether every team's state for the checkpoint is in (then it is the last set)."""
        if self.pending is None or not set(self.pending) >= set(self.teams):
            return False
        self.states = self.pending
        self.pending = None
        return True

    def restore(self, states: dict[str, dict[str, Any]], versions: dict[str, int]) -> None:
        """Continue from a checkpoint's states; workers hold the initial weights and the
        versions continue, so that they take the resumed ones."""
        self.states = states
        self.weights = {t: (int(v), []) for t, v in versions.items()}
        self.updates = {t: int(s["updates"]) for t, s in states.items() if t in self.teams}

    def final_states(self) -> tuple[list[str], list[LearnerResult]]:
        """Every learner's final state, after its call in flight (also of one whose last call
        ended after a stop request, with no call in flight); event lines for those that gave
        none, and the on-policy learners' last replies (their segments' lags and drops)."""
        import ray

        states: dict[str, dict[str, Any]] = {}
        lines: list[str] = []
        last: list[LearnerResult] = []
        for team in [t for t in self.teams if t in self.handles]:
            ref = self.refs.get(team)
            try:
                if ref is not None:
                    out = ray.get(ref, timeout=60)
                    self.updates[team] = out.updates
                    if team in self.segment_teams:
                        self._count_segments(team, out)
                        last.append(out)
                states[team] = ray.get(self.handles[team].state_dict.remote(), timeout=60)
            except (ray.exceptions.RayError, TrainingDiverged) as exc:
                logger.warning(
                    "run %s: learner %s gave no final state: %r", self.run_config.name, team, exc
                )
                lines.append(f"learner {team} gave no final state ({type(exc).__name__})")
        self.refs.clear()
        if states or not self.teams:
            self.states = {**self.states, **states}
        return lines, last
