"""Blue as an opponent pool in a distributed run: the pool's book (``agents.league``), each
member's weights put in the object store once, and the joins and leaves for the feed.

    pool = RunLeague(run)                     # run.league is set
    arg = pool.worker_arg()                   # what a rollout worker needs to play the pool
    pool.record(episode)                      # a battle against a member, for its win rate
    events = pool.follow(missing, episode, red_weights_ref)   # drops and snapshots

The coordinator holds its lock around ``record`` and ``worker_arg`` (``follow`` takes it
itself, and releases it while a snapshot's gate matches play).
"""

from __future__ import annotations

import threading
from typing import Any

from agents.league import League, event_text, take_snapshot
from agents.rollout import EpisodeResult
from agents.run_config import RunConfig
from agents.teams import snapshot_builder, team_spec


class RunLeague:
    """The opponent pool of one run and what the rollout workers play of it."""

    def __init__(self, run: RunConfig, lock: threading.Lock) -> None:
        assert run.league is not None
        self.run = run
        self.lock = lock
        self.book = League(run.league)
        self.refs: dict[str, Any] = {}  # snapshot id -> its weights in the object store
        self.events: list[dict[str, Any]] = []  # joins and leaves, for the feed
        learner = run.red.config  # type: ignore[union-attr]
        self.build_member = snapshot_builder(learner, team_spec(run.scenario, "red"), "cpu")

    def worker_arg(self) -> dict[str, Any]:
        """Each member's share, and the object-store reference of every snapshot's weights
        (put once; in a list, so Ray passes the reference and a worker fetches only the
        members new to it).  Call with the lock held."""
        import ray

        playable = self.book.playable
        for member_id, w in playable.items():
            if member_id not in self.refs:
                self.refs[member_id] = ray.put(w)
        for gone in [m for m in self.refs if m not in playable]:
            del self.refs[gone]
        return {
            "probs": self.book.probabilities(),
            "refs": {m: [ref] for m, ref in self.refs.items()},
        }

    def record(self, episode: EpisodeResult) -> None:
        """A battle against one member, for its live win rate (call with the lock held)."""
        self.book.record(episode.opponent, episode.red_outcome)

    def status(self, episode: int) -> dict[str, Any]:
        """The pool as ``GET /runs/{id}/league`` shows it (call with the lock held)."""
        return {
            "episode": episode,
            "sampler": self.book.cfg.sampler,
            "members": self.book.table(),
            "departed": [
                {k: v for k, v in m.as_dict().items() if k != "recent"}
                for m in self.book.departed.values()
            ],
        }

    def follow(self, missing: list[str], episode: int, red_ref: Any) -> list[str]:
        """Drop members a worker could not load or whose files vanished; take a snapshot of
        red's latest published weights (``red_ref``, None when none is published) when one
        is due.  Returns the lines for the run's events."""
        import ray

        book = self.book
        notes: list[str] = []
        with self.lock:
            events = book.check_files(episode)
            for member_id in missing:
                seen = len(book.events)
                book.drop(member_id, episode, "a rollout worker could not load it")
                events += book.events[seen:]
            ref = red_ref if red_ref is not None and book.snapshot_due(episode) else None
        if ref is not None:
            try:
                weights = ray.get(ref, timeout=60)
            except ray.exceptions.RayError as exc:  # the learner died: the next one will do
                notes.append(f"league snapshot postponed ({type(exc).__name__})")
                weights = None
            if weights is not None:
                # The gate's matches (if any) play here, in this thread: seconds per snapshot.
                events += take_snapshot(
                    book, episode, weights, self.build_member, self.run.scenario, lock=self.lock
                )
        with self.lock:
            self.events.extend(events)
        return notes + [event_text(e) for e in events]
