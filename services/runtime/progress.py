"""A distributed run's progress as results arrive, and what observers read of it.

    progress = RunProgress(book, fleet, learners, pool, lock)
    accepted = progress.record(rollout_result)    # a worker's episodes, numbered into the log
    progress.report(now, workers, spi)            # a throughput row when one is due
    status = progress.status(workers, target_workers)

This is where a worker's episodes get their numbers: an episode exists only when a worker's
call returns it, and the run book (``agents.run_loop.RunBook``) numbers it into the run's log
exactly once.  Beside the log it counts the steps, the seconds workers spent (stepping, and
of it inference, scripted teams and simulation; transfer after it), the policy lags (an
off-policy team's when a worker's result arrives, an on-policy team's when its learner
consumes the segment), the throughput rows, and the wall-clock time each episode left its
worker.  Observers (the run host's poll, the control plane) read it from other threads, under
the coordinator's lock.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from typing import Any

from agents.metrics import EpisodeRecord
from agents.rollout import EpisodeResult
from agents.run_loop import RunBook
from services.runtime.fleet import WorkerFleet
from services.runtime.learner_set import LearnerSet
from services.runtime.messages import HostStatus, LearnerResult, RolloutResult
from services.runtime.run_league import RunLeague
from services.runtime.throughput import Throughput, lag_stats


class RunProgress:
    """What a run's results leave behind: its log, counters, lags and throughput rows."""

    def __init__(
        self,
        book: RunBook,
        fleet: WorkerFleet,
        learners: LearnerSet,
        pool: RunLeague | None,
        lock: threading.Lock,
    ) -> None:
        self.book = book
        self.fleet = fleet
        self.learners = learners
        self.pool = pool
        self._lock = lock
        self.worker_time = {"step_s": 0.0, "call_s": 0.0}
        self.lags: deque[int] = deque(maxlen=20_000)
        self.reported_at: list[float] = []  # wall clock each episode left its worker
        self.meter = Throughput(book.out_dir, learners.updates)

    def record(self, out: RolloutResult) -> int:
        """Count a worker's result and number its episodes into the log; how many it added
        (an episode beyond the budget is not)."""
        segment_teams = self.learners.segment_teams
        with self._lock:
            self.book.add_steps(out.steps)
            self.worker_time["step_s"] += out.step_s
            self.worker_time["call_s"] += out.call_s
            for part, seconds in out.seconds.items():
                self.worker_time[part] = self.worker_time.get(part, 0.0) + float(seconds)
            weights = self.learners.weights
            for team, version in out.versions.items():
                # On-policy teams: the lag that matters is at consumption (the learner's).
                if team in weights and team not in segment_teams:
                    self.lags.append(weights[team][0] - int(version))
            accepted = 0
            for ep in out.episodes:
                ep = ep if isinstance(ep, EpisodeResult) else EpisodeResult(**ep)
                if self.book.add_episode(ep) is not None:
                    accepted += 1
                    self.reported_at.append(out.reported_at)
                    if self.pool is not None:
                        self.pool.record(ep)
            self.fleet.count(out.worker, accepted)
        return accepted

    def segments_used(self, team: str, out: LearnerResult) -> None:
        """An on-policy learner's reply (under the lock): its consumption lags, and an event
        when it dropped segments."""
        self.lags.extend(out.lags)
        if out.stale or out.lost:
            self.book.events.append(
                f"learner {team} dropped {out.stale} stale and {out.lost} lost "
                f"segments at episode {self.book.log.episodes}"
            )

    def report(self, now: float, workers: int, spi: dict[str, dict[str, float]]) -> None:
        """A throughput row of the rates since the last one, into the CSV and the book."""
        with self._lock:
            row = self.meter.add(
                now,
                episodes=self.book.log.episodes,
                env_steps=self.book.env_steps,
                workers=workers,
                updates=self.learners.updates,
                lag=lag_stats(self.lags),
                spi=spi,
            )
        self.meter.write(row)
        self.book.add_throughput(row)

    # -- for observers (other threads) ------------------------------------------------------
    def status(self, workers: int, target_workers: int, resumed_at: int = 0) -> HostStatus:
        """The run's progress (the run host's poll); ``resumed_at``: the episodes restored
        from a checkpoint, which only the host knows."""
        with self._lock:
            log = self.book.log
            return HostStatus(
                episodes=log.episodes,
                target_episodes=self.book.run.episodes,
                env_steps=self.book.env_steps,
                workers=workers,
                target_workers=target_workers,
                updates=dict(self.learners.updates),
                win_rates=log.rates(),
                versions=self.learners.versions(),
                policy_lag=dict(lag_stats(self.lags)),
                resumed_at=resumed_at,
                league=None if self.pool is None else self.pool.status(log.episodes),
            )

    def since(
        self, episodes: int, throughput: int, events: int, league: int = 0
    ) -> tuple[
        list[EpisodeRecord], list[float], list[dict[str, float]], list[str], list[dict[str, Any]]
    ]:
        """Episode records past the given counts with the wall-clock time each left its
        worker (NaN for episodes restored from a checkpoint), throughput rows, events and
        league events (members joining and leaving)."""
        with self._lock:
            history = self.book.log.history
            restored = len(history) - len(self.reported_at)
            pool_events = [] if self.pool is None else self.pool.events
            return (
                history[episodes:],
                [math.nan] * max(0, restored - episodes)
                + self.reported_at[max(0, episodes - restored) :],
                self.meter.rows[throughput:],
                self.book.events[events:],
                pool_events[league:],
            )
