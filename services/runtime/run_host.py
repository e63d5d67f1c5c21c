"""One training run's home on Ray: its coordinator, running in a thread of a detached actor.

The control plane (``services.control.manager``) never runs a coordinator in its own process: it
starts a :class:`RunHost` as a detached, named Ray actor (``run-<id>``), so that the run goes
on training while the control plane restarts, and a new control plane finds it again by name.

The host turns what the coordinator records into a feed of numbered items that the control
plane pulls with :meth:`RunHost.poll`::

    (seq, "episode", EpisodeRecord fields)      one per finished episode, in order
    (seq, "throughput", throughput row)         every ``report_every_s`` seconds
    (seq, "log", {"text": ...})                 scaling, worker and learner deaths, resumes
    (seq, "league", {"event", "member", ...})   a league member joined, left or was refused

``poll(after)`` also acknowledges: items up to ``after`` are stored by the caller and are
dropped here, so a host's memory does not grow with a long run.  Host states:
``starting``, ``running``, then ``succeeded`` (episode budget reached), ``stopped`` (asked
to), ``suspended`` (the control plane shut down and asked for a final checkpoint: resumed
when it comes back) or ``failed`` (with the reason, and the traceback as ``detail`` when an
exception ended it).

Like the other actors this is a plain class; ``services.control.manager`` wraps it with
``ray.remote``.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from dataclasses import asdict
from pathlib import Path

from agents.run_config import RunConfig
from services.runtime.messages import FeedItem, HostReport, Placement

logger = logging.getLogger(__name__)

TERMINAL = ("succeeded", "stopped", "failed", "suspended")


class RunHost:
    """A run's detached Ray actor: its coordinator in a thread, a numbered feed to poll."""

    def __init__(self, run_json: str, out_dir: str, resume: bool = False) -> None:
        from services.runtime.coordinator import RunCoordinator

        self.run = RunConfig.model_validate_json(run_json)
        self.out_dir = Path(out_dir)
        self.coordinator = RunCoordinator(self.run, self.out_dir)
        self.resume = resume
        self.state = "starting"
        self.reason: str | None = None
        self.detail: str | None = None  # the traceback of an exception that ended the run
        self.resumed_at = 0  # episodes restored from a checkpoint
        self._feed: list[FeedItem] = []
        self._seq = 0
        # episodes, throughput rows, events and league events taken from the coordinator
        self._cursors = [0, 0, 0, 0]
        self._asked: str | None = None  # "stop" or "suspend"
        self._lock = threading.Lock()
        # One collection at a time (a poll and the run's end may collect at once), and none
        # while a resume restores the history that the control plane has already stored.
        self._collecting = threading.Lock()
        self._restored = not resume
        self._thread = threading.Thread(target=self._main, name="run-host", daemon=True)
        self._thread.start()

    # -- the run ---------------------------------------------------------------------------
    def _main(self) -> None:
        from agents import checkpoint, run_folder

        try:
            if self.resume:
                latest = run_folder.latest(self.out_dir)
                if latest is not None:
                    self.coordinator.restore(checkpoint.load(latest))
                # The restored history is already stored by the control plane: the feed
                # starts past it (until then a poll collects nothing).
                with self._collecting:
                    self.resumed_at = self.coordinator.log.episodes
                    self._cursors = [
                        self.resumed_at,
                        0,
                        max(0, len(self.coordinator.events) - 1),
                        len(self.coordinator.league_events),
                    ]
                    self._restored = True
            self.coordinator.start()
            with self._lock:
                if self.state == "starting":
                    self.state = "running"
            result = self.coordinator.run()
            with self._lock:
                if self._asked == "suspend":
                    self.state = "suspended"
                elif self._asked == "stop":
                    self.state = "stopped"
                elif result.stopped_reason:
                    self.state, self.reason = "failed", result.stopped_reason
                else:
                    self.state = "succeeded"
        except Exception as exc:
            with self._lock:
                self.state = "failed"
                self.reason = f"{type(exc).__name__}: {exc}"
                self.detail = traceback.format_exc()
            logger.exception("run %s failed", self.run.name)
        finally:
            self._collect()

    # -- what the control plane calls ------------------------------------------------------
    def poll(self, after: int, limit: int = 10_000) -> HostReport:
        """Feed items past ``after`` (items up to it are dropped: the caller has them)."""
        self._collect()
        with self._lock:
            self._feed = [item for item in self._feed if item.seq > after]
            items = self._feed[:limit]
            return HostReport(
                state=self.state,
                reason=self.reason,
                detail=self.detail,
                items=items,
                done=self.state in TERMINAL and len(items) == len(self._feed),
                status=self.coordinator.status(self.resumed_at),
            )

    def _collect(self) -> None:
        with self._collecting:
            if self._restored:
                self._collect_new()

    def _collect_new(self) -> None:
        """Feed what the coordinator recorded past the cursors."""
        episodes, reported, rows, events, league = self.coordinator.since(*self._cursors)
        with self._lock:
            self._cursors[0] += len(episodes)
            self._cursors[1] += len(rows)
            self._cursors[2] += len(events)
            self._cursors[3] += len(league)
            for kind, payloads in (
                (
                    "episode",
                    [
                        {**asdict(r), "reported_at": t}
                        for r, t in zip(episodes, reported, strict=True)
                    ],
                ),
                ("throughput", rows),
                ("log", [{"text": e} for e in events]),
                ("league", league),  # a member joined, left or was refused
            ):
                for payload in payloads:
                    self._seq += 1
                    self._feed.append(FeedItem(self._seq, kind, payload))

    def scale(self, workers: int) -> int | str:
        """Ask for ``workers`` rollout workers: the number it will have, or why it cannot."""
        if self.state not in ("starting", "running"):
            return f"the run is {self.state}; only a running run can be scaled"
        try:
            return int(self.coordinator.scale(workers))
        except ValueError as exc:
            return str(exc)

    def max_workers(self) -> int:
        """Workers the cluster can place beside the run's learners."""
        return self.coordinator.max_workers()

    def stop(self) -> str:
        """Ask the run to stop; the host's state (its final one if it has already ended)."""
        return self._ask("stop", "stopped by request")

    def suspend(self) -> str:
        """Stop with a final checkpoint so that a later host resumes where this one ended."""
        return self._ask("suspend", "suspended: the control plane shut down")

    def _ask(self, what: str, reason: str) -> str:
        with self._lock:
            if self.state in TERMINAL:
                return self.state
            self._asked = self._asked or what
        self.coordinator.stop(reason)
        return "stopping"

    def wait(self, timeout: float) -> str:
        """Block until the run has ended (or ``timeout`` seconds); returns the state."""
        deadline = time.monotonic() + timeout
        while self._thread.is_alive() and time.monotonic() < deadline:
            self._thread.join(timeout=min(0.5, max(0.0, deadline - time.monotonic())))
        return self.state

    def where(self) -> Placement:
        """The host's node and process."""
        import os

        import ray

        return Placement(ray.get_runtime_context().get_node_id(), os.getpid())
