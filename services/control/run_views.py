"""The runs' stored items in memory: metrics replies, event feeds, the latest record.

    views = RunViews(store)
    views.add(run_id, "log", {"text": "scale to 3 workers requested"})  # stored, then shown
    views.append_host_items(run_id, items, host_cursor=12, progress={...})  # the poller
    views.metrics(run_id, ["red_win_rate"], None, None); views.events_after(run_id, 40)

Every item of a run is numbered (its Server-Sent Event id) and stored before it is shown.
The first read of a run loads its items from the store; after that the view answers from
memory.  Two locks, always taken in this order: ``writes`` numbers and stores items (held
across the database write; ``services.control.manager`` also takes it for admission and stops) and
``_lock`` guards the views, never held across a database write, so a reader never waits for
SQLite.
"""

from __future__ import annotations

import bisect
import json
import math
import threading
from collections import OrderedDict, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import sqlalchemy as sa

from agents.metrics import COLUMNS as EPISODE_COLUMNS
from services.control.errors import InvalidInput, NotFound
from services.control.store import RunRecord, Store
from services.runtime.messages import FeedItem
from services.runtime.throughput import THROUGHPUT_COLUMNS

STATES = ("pending", "running", "succeeded", "failed", "stopped")
FINAL_STATES = ("succeeded", "failed", "stopped")
# Episode series: the records' fields, each team's reward averaged over the run's window, and
# when the episode was reported.
EPISODE_METRICS = tuple(c for c in EPISODE_COLUMNS if c != "episode") + (
    "red_mean_reward",
    "blue_mean_reward",
    "reported_at",  # Unix time the episode left its rollout worker
)
THROUGHPUT_METRICS = tuple(c for c in THROUGHPUT_COLUMNS if c != "episodes")
METRICS = EPISODE_METRICS + THROUGHPUT_METRICS
LOGS_IN_METRICS = 500  # the latest log and state items sent with a metrics reply


def clean(value: Any) -> Any:
    """NaN and infinities as null: JSON has no such numbers and browsers refuse them."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    return value


def dumps(value: Any) -> str:
    """Compact JSON with NaN as null."""
    return json.dumps(clean(value), separators=(",", ":"), allow_nan=False)


@dataclass
class RunView:
    """A run's stored items, in memory: the source of metrics replies and event streams."""

    window: int
    seq: list[int] = field(default_factory=list)
    raw: list[tuple[int, str, str]] = field(default_factory=list)  # (seq, kind, data JSON)
    episodes: dict[str, list[Any]] = field(default_factory=dict)
    throughput: dict[str, list[Any]] = field(default_factory=dict)
    recent: dict[str, deque[float]] = field(default_factory=dict)
    logs: list[dict[str, Any]] = field(default_factory=list)  # log and state items
    league: list[dict[str, Any]] = field(default_factory=list)  # league members joining, leaving
    state: str | None = None  # the latest state item's
    replies: dict[tuple[Any, ...], bytes] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.episodes = {"episode": [], **{m: [] for m in EPISODE_METRICS}}
        self.throughput = {"episode": [], **{m: [] for m in THROUGHPUT_METRICS}}
        self.recent = {t: deque(maxlen=self.window) for t in ("red", "blue")}

    @property
    def last_seq(self) -> int:
        """The number of the newest item held (0 when none)."""
        return self.seq[-1] if self.seq else 0

    def add(self, seq: int, kind: str, data: str) -> None:
        """Hold one numbered item and add it to the metric columns it feeds."""
        self.seq.append(seq)
        self.raw.append((seq, kind, data))
        self.replies.clear()
        if kind == "episode":
            rec = json.loads(data)
            self.episodes["episode"].append(rec["episode"])
            for team in ("red", "blue"):
                r = rec.get(f"{team}_return")
                if r is not None:
                    self.recent[team].append(float(r))
            for m in EPISODE_METRICS:
                self.episodes[m].append(rec.get(m))
        elif kind in ("log", "state"):
            item = json.loads(data)
            self.logs.append({"seq": seq, "kind": kind, **item})
            if kind == "state":
                self.state = item["state"]
        elif kind == "league":
            self.league.append({"seq": seq, **json.loads(data)})
        elif kind == "throughput":
            row = json.loads(data)
            self.throughput["episode"].append(row.get("episodes"))
            for m in THROUGHPUT_METRICS:
                self.throughput[m].append(row.get(m))

    def after(self, seq: int) -> list[tuple[int, str, str]]:
        """The items numbered after ``seq``, in order."""
        return self.raw[bisect.bisect_right(self.seq, seq) :]


class RunViews:
    """Each run's items in memory, the latest ``kept`` runs read."""

    kept = 64

    def __init__(self, store: Store) -> None:
        self.store = store
        self.writes = threading.RLock()
        self._lock = threading.RLock()
        self._views: OrderedDict[str, RunView] = OrderedDict()

    # -- the runs as the store lists them ---------------------------------------------------
    def database_mode(self) -> str:
        """How the store keeps its data: ``wal`` (SQLite, readers never wait for the writer)
        or ``postgresql``."""
        return self.store.mode

    def runs(
        self, states: Sequence[str] | None, limit: int, offset: int
    ) -> tuple[list[RunRecord], int]:
        """One page of runs, newest first, optionally only some states; with the total count."""
        return self.store.runs(states=states, limit=limit, offset=offset)

    def running(self) -> list[RunRecord]:
        """The running runs' rows."""
        return self.store.runs(states=["running"], limit=1_000_000)[0]

    def counts(self) -> dict[str, int]:
        """How many runs are in each state."""
        return {s: self.store.runs(states=[s], limit=0)[1] for s in STATES}

    # -- each run's items ---------------------------------------------------------------------
    def view(self, run_id: str) -> RunView:
        """The run's view, read from the store the first time (no item is written meanwhile)."""
        with self._lock:
            view = self._views.get(run_id)
            if view is not None:
                self._views.move_to_end(run_id)
                return view
        with self.writes:
            with self._lock:
                view = self._views.get(run_id)
            if view is not None:  # another reader loaded it while this one waited
                return view
            row = self.store.run(run_id)
            if row is None:
                raise NotFound(f"run {run_id!r} not found")
            view = RunView(window=int(row.config.get("metrics_window", 100)))
            for seq, kind, _, data in self.store.items(run_id):
                view.add(seq, kind, data)
            with self._lock:
                self._views[run_id] = view
                while len(self._views) > self.kept:
                    self._views.popitem(last=False)
            return view

    def forget(self, run_id: str) -> None:
        """Drop the run's view (its stored items changed): the next read loads them again."""
        with self._lock:
            self._views.pop(run_id, None)

    def _catch_up(self, run_id: str, view: RunView) -> None:
        """Add what another replica stored after the view's last item (the caller holds
        ``writes``): items are numbered after the store's last, not this process's."""
        for seq, kind, _, data in self.store.items(run_id, after=view.last_seq):
            with self._lock:
                view.add(seq, kind, data)

    def follow(self) -> None:
        """Bring every view in memory up to the store (a replica that does not poll)."""
        with self._lock:
            views = list(self._views.items())
        with self.writes:
            for run_id, view in views:
                self._catch_up(run_id, view)

    def add(self, run_id: str, kind: str, payload: dict[str, Any]) -> None:
        """Store one item of the run (numbered after its last) and add it to the view."""
        data = dumps(payload)
        for attempt in (1, 2):  # another replica may number the same item at the same time
            with self.writes:
                view = self.view(run_id)
                self._catch_up(run_id, view)
                seq = view.last_seq + 1
                try:
                    self.store.append_items(run_id, [(seq, kind, None, data)])
                except sa.exc.IntegrityError:
                    if attempt == 2:
                        raise
                    continue
                with self._lock:
                    view.add(seq, kind, data)
                return

    def append_host_items(
        self, run_id: str, items: list[FeedItem], host_cursor: int, progress: dict[str, Any]
    ) -> None:
        """A host's new feed items, numbered and stored with the run's progress and cursor
        in one transaction; episodes get each team's reward averaged over the window."""
        with self.writes:
            view = self.view(run_id)
            self._catch_up(run_id, view)
            with self._lock:
                seq = view.last_seq
                recent = {t: deque(q, maxlen=view.window) for t, q in view.recent.items()}
            stored = []
            for _, kind, payload in items:
                seq += 1
                if kind == "episode":
                    payload = {**payload, **mean_rewards(payload, recent)}
                ep = payload.get("episode") if kind == "episode" else payload.get("episodes")
                stored.append((seq, kind, ep, dumps(payload)))
            self.store.append_items(run_id, stored, host_cursor=host_cursor, progress=progress)
            with self._lock:
                for s, kind, _, data in stored:
                    view.add(s, kind, data)

    def events_after(self, run_id: str, after: int) -> tuple[list[tuple[int, str, str]], bool]:
        """Items past ``after``, and whether the run has ended (nothing more will come)."""
        view = self.view(run_id)
        with self._lock:
            return view.after(after), view.state in FINAL_STATES

    def metrics(
        self,
        run_id: str,
        names: list[str] | None,
        start: int | None,
        end: int | None,
    ) -> bytes:
        """The run's metric history as JSON columns, cached until the next item arrives."""
        _check_metrics(names, start, end)
        view = self.view(run_id)
        with self._lock:
            return self._reply(view, run_id, names, start, end)

    def metrics_now(
        self, run_id: str, names: list[str] | None, start: int | None, end: int | None
    ) -> bytes | None:
        """``metrics`` where it needs no wait: the run's view is in memory and its lock free
        at once; else None (the event loop calls this, and hands a None to a thread)."""
        _check_metrics(names, start, end)
        if not self._lock.acquire(blocking=False):
            return None
        try:
            view = self._views.get(run_id)
            return None if view is None else self._reply(view, run_id, names, start, end)
        finally:
            self._lock.release()

    def _reply(
        self,
        view: RunView,
        run_id: str,
        names: list[str] | None,
        start: int | None,
        end: int | None,
    ) -> bytes:
        """The metrics reply from ``view`` (built once per item; the caller holds the lock)."""
        key = (tuple(names or ()), start, end)
        reply = view.replies.get(key)
        if reply is not None:
            return reply
        wanted = set(names) if names else set(METRICS)
        body = {
            "run_id": run_id,
            "last_event_id": view.last_seq,
            "episodes": _columns(view.episodes, wanted, start, end),
            "throughput": _columns(view.throughput, wanted, start, end),
            "logs": view.logs[-LOGS_IN_METRICS:],
        }
        reply = dumps(body).encode()
        view.replies[key] = reply
        return reply

    def league(self, run_id: str) -> dict[str, Any]:
        """A league run's pool as its host last reported it, with the joins and leaves."""
        row = self.store.run(run_id)
        if row is None:
            raise NotFound(f"run {run_id!r} not found")
        if row.config.get("blue", {}).get("kind") != "league":
            raise NotFound(f"run {run_id!r} has no league: its blue team is not a league")
        pool = row.progress.get("league") or {}
        view = self.view(run_id)
        with self._lock:
            events = list(view.league)
        return {
            "run_id": run_id,
            "episode": pool.get("episode", 0),
            "sampler": pool.get("sampler", row.config["blue"].get("sampler")),
            "members": pool.get("members", []),
            "departed": pool.get("departed", []),
            "events": events,
        }

    def latest(self, run_id: str) -> dict[str, Any]:
        """The run's latest episode record and throughput row (None where there is none)."""
        view = self.view(run_id)
        with self._lock:
            ep = {k: v[-1] for k, v in view.episodes.items()} if view.episodes["episode"] else None
            tp = (
                {k: v[-1] for k, v in view.throughput.items()}
                if view.throughput["episode"]
                else None
            )
            return {"episode": ep, "throughput": tp}


def _check_metrics(names: list[str] | None, start: int | None, end: int | None) -> None:
    """Refuse unknown metric names and an episode range that ends before it starts."""
    for name in names or ():
        if name not in METRICS:
            raise InvalidInput(
                ("query", "name"), f"unknown metric {name!r}; known: {', '.join(METRICS)}"
            )
    if start is not None and end is not None and start > end:
        raise InvalidInput(("query", "start"), f"start ({start}) must not exceed end ({end})")


def mean_rewards(rec: dict[str, Any], recent: dict[str, deque[float]]) -> dict[str, float | None]:
    """Each team's reward averaged over the window, with ``rec``'s return added to ``recent``."""
    out: dict[str, float | None] = {}
    for team in ("red", "blue"):
        r = rec.get(f"{team}_return")
        if r is not None and math.isfinite(float(r)):
            recent[team].append(float(r))
        q = recent[team]
        out[f"{team}_mean_reward"] = sum(q) / len(q) if q else None
    return out


def _columns(
    series: dict[str, list[Any]], wanted: set[str], start: int | None, end: int | None
) -> dict[str, list[Any]]:
    episodes = series["episode"]
    lo = 0 if start is None else _first_at_least(episodes, start)
    hi = len(episodes) if end is None else _first_above(episodes, end)
    out = {"episode": episodes[lo:hi]}
    for name, values in series.items():
        if name in wanted:
            out[name] = values[lo:hi]
    return out


def _first_at_least(values: list[Any], x: int) -> int:
    return bisect.bisect_left(values, x)


def _first_above(values: list[Any], x: int) -> int:
    return bisect.bisect_right(values, x)
