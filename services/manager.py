"""The run manager: the control plane's logic, with no HTTP in it.

    manager = RunManager(settings, Store(settings.database)); manager.start()
    run = manager.submit(config, submission_id="nightly-7")    # pending, then running
    manager.scale(run["id"], 3); manager.stop(run["id"])

It keeps every run in the store and drives each running one through its host, a detached
Ray actor (``services.run_host.RunHost``) that holds the run's coordinator.  A poller thread
admits pending runs when the cluster has room, pulls each host's new items (episodes,
throughput rows, logs) every ``poll_interval_s``, stores them with the run's progress in one
transaction and appends them to the run's in-memory view that the HTTP handlers read
(metrics history, Server-Sent Events).  The manager is never on the data path: transitions
and weights go between workers, replay and learners only.

Restarts: with a Ray address, hosts outlive the control plane and are found again by name
(``run-<id>-<generation>``), resuming the feed after the last stored item.  With the embedded
Ray, shutdown suspends every run with a final checkpoint; at the next start each is resumed
from its latest checkpoint by a new host (episodes stored past that checkpoint, if the
control plane died without suspending, are dropped: the resumed run plays them again).
"""

from __future__ import annotations

import bisect
import json
import logging
import math
import re
import secrets
import threading
import time
import uuid
from collections import OrderedDict, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents import run_folder
from agents.metrics import COLUMNS as EPISODE_COLUMNS
from agents.run_config import LEARNING_KINDS, FrozenTeam, RunConfig
from agents.teams import check_league_run
from envs.config import ScenarioConfig
from services.coordinator import THROUGHPUT_COLUMNS, cpus_needed, placeable_workers
from services.crossplay import CrossplayCreate
from services.logs import run_extra
from services.policies import CheckpointPolicySpec, EvaluationCreate
from services.ray_runtime import NAMESPACE
from services.run_host import TERMINAL as HOST_TERMINAL
from services.settings import ServiceSettings
from services.store import JOBS, Store

logger = logging.getLogger(__name__)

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
REPLAY_FORMATS = {"acmi": "text/plain", "gif": "image/gif", "json": "application/json"}


class NotFound(Exception):
    """An unknown run, evaluation, checkpoint or replay (HTTP 404)."""


class Conflict(Exception):
    """A request the object's state does not allow (HTTP 409)."""


class InvalidInput(Exception):
    """A value out of its allowed range (HTTP 422); ``loc`` names the field."""

    def __init__(self, loc: tuple[str | int, ...], message: str) -> None:
        super().__init__(message)
        self.loc = loc
        self.message = message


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
        return self.seq[-1] if self.seq else 0

    def add(self, seq: int, kind: str, data: str) -> None:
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
        return self.raw[bisect.bisect_right(self.seq, seq) :]


class RunManager:
    views_kept = 64

    def __init__(self, settings: ServiceSettings, store: Store) -> None:
        self.settings = settings
        self.store = store
        self.data_dir = settings.data_dir.resolve()
        self.embedded = settings.resolved_ray_address is None
        self.hosts: dict[str, Any] = {}  # run id -> host actor handle (running runs)
        self.needs: dict[str, float] = {}  # run id -> Ray CPUs it reserves
        self.evals: dict[str, Any] = {}  # evaluation id -> ObjectRef of its task
        # cross-play id -> (request, pair -> ObjectRef, pair -> result so far)
        self.crossplays: dict[str, tuple[Any, dict[Any, Any], dict[Any, Any]]] = {}
        self.views: OrderedDict[str, RunView] = OrderedDict()
        self.cluster: dict[str, float] = {}
        self.poll_errors: dict[str, str] = {}
        # Two locks, always taken in this order: ``_writes`` serializes what changes a run's
        # stored state and items (admission, stops, item numbers) and is held across the
        # database write; ``_lock`` guards the in-memory maps and views and is never held
        # across a database write or a Ray call, so a reader (a metrics request, an event
        # stream) never waits for SQLite.
        self._writes = threading.RLock()
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.started = False

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Connect to Ray, reattach to or resume the runs left running, start polling."""
        from services.ray_runtime import ensure_ray

        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.cluster = ensure_ray(self.settings.resolved_ray_address)
        rows, _ = self.store.runs(states=["running"], limit=1_000_000)
        for row in sorted(rows, key=lambda r: r["created_at"]):
            self._recover(row)
        for table in JOBS:
            jobs, _ = self.store.jobs(table, states=["running"], limit=1_000_000)
            for job in jobs:
                self.store.update_job(
                    table,
                    job["id"],
                    state="failed",
                    reason="the control plane restarted while it ran",
                )
        self._thread = threading.Thread(target=self._loop, name="run-poller", daemon=True)
        self._thread.start()
        self.started = True

    def shutdown(self, timeout: float = 120.0) -> None:
        """Stop polling; with the embedded Ray, suspend every run with a final checkpoint."""
        import ray

        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        if self.embedded and self.hosts:
            with self._lock:
                hosts = dict(self.hosts)
            try:
                ray.get([h.suspend.remote() for h in hosts.values()], timeout=30)
                ray.get([h.wait.remote(timeout) for h in hosts.values()], timeout=timeout + 30)
            except ray.exceptions.RayError as exc:  # what it left is resumed from its checkpoint
                logger.warning(
                    "shutdown: not every run confirmed its final checkpoint (%s: %s)",
                    type(exc).__name__,
                    exc,
                )
            for run_id in hosts:
                self._poll_run(run_id, final=True)
        self.started = False

    def _host_name(self, run_id: str, generation: int) -> str:
        return f"run-{run_id}-{generation}"

    def _recover(self, row: dict[str, Any]) -> None:
        """A run the store says is running: find its host, or resume it from its checkpoint."""
        import ray

        try:
            host = ray.get_actor(self._host_name(row["id"], row["generation"]), namespace=NAMESPACE)
            ray.get(host.where.remote(), timeout=30)
        except (ValueError, ray.exceptions.RayError):
            host = None
        run = RunConfig.model_validate(row["config"])
        if host is not None:
            self._add_log(row["id"], "control plane restarted: reattached to the running run")
            with self._lock:
                self.hosts[row["id"]] = host
                self.needs[row["id"]] = cpus_needed(
                    run, row["progress"].get("target_workers", run.distributed.workers)
                )
            return
        self._resume(row, run)

    def _resume(self, row: dict[str, Any], run: RunConfig) -> None:
        out_dir = Path(row["out_dir"])
        kept = max(run_folder.by_episode(out_dir), default=0)
        dropped = self.store.drop_episodes_after(row["id"], kept)
        with self._lock:
            self.views.pop(row["id"], None)
        text = f"control plane restarted: resumed from the checkpoint at episode {kept}"
        if dropped:
            text += f" ({dropped} later episodes will be played again)"
        self._add_log(row["id"], text)
        generation = int(row["generation"]) + 1
        self.store.update_run(row["id"], generation=generation, host_cursor=0)
        self._launch(row["id"], run, out_dir, generation, resume=True)

    # -- submitting and controlling runs ------------------------------------------------------
    def check_run(self, run: RunConfig) -> RunConfig:
        """Refuse what the cluster cannot place or the server must not read; resolve paths."""
        cpus = self.cluster_cpus()
        most = placeable_workers(run, cpus)
        if run.distributed.workers > most:
            raise InvalidInput(
                ("body", "config", "distributed", "workers"),
                f"workers must be between 1 and {most} on this cluster ({cpus:g} CPUs, "
                f"{run.distributed.worker_cpus:g} per worker beside the learners), "
                f"got {run.distributed.workers}",
            )
        values = run.model_dump(mode="json")
        for team in ("red", "blue"):
            cfg = run.team(team)
            if isinstance(cfg, FrozenTeam):
                values[team]["checkpoint"] = str(self._frozen_path((team,), cfg.checkpoint))
        if run.league is not None:
            for k, member in enumerate(run.league.frozen):
                loc = ("blue", "frozen", k)
                values["blue"]["frozen"][k]["checkpoint"] = str(
                    self._frozen_path(loc, member.checkpoint)
                )
        resolved = RunConfig.model_validate(values)
        try:
            check_league_run(resolved)
        except ValueError as exc:
            raise InvalidInput(("body", "config", "blue", "frozen"), str(exc)) from None
        return resolved

    def _resolved(self, run: RunConfig) -> dict[str, Any]:
        """The config as stored: frozen checkpoints as absolute paths (when they resolve)."""
        values = run.model_dump(mode="json")
        for team in ("red", "blue"):
            cfg = run.team(team)
            if isinstance(cfg, FrozenTeam):
                values[team]["checkpoint"] = str((self.data_dir / cfg.checkpoint).resolve())
        if run.league is not None:
            for k, member in enumerate(run.league.frozen):
                path = (self.data_dir / member.checkpoint).resolve()
                values["blue"]["frozen"][k]["checkpoint"] = str(path)
        return values

    def _frozen_path(self, where: tuple[str | int, ...], given: str) -> Path:
        path = (self.data_dir / given).resolve()
        if not path.is_relative_to(self.data_dir) or not re.fullmatch(
            run_folder.NAME_PATTERN[1:-1], path.name
        ):
            raise InvalidInput(
                ("body", "config", *where, "checkpoint"),
                "checkpoint must name a checkpoint inside the server's runs folder, as "
                f"RUN_ID/checkpoints/ckpt-NNNNNNNN.pt, got {given!r}",
            )
        if not path.is_file():
            raise InvalidInput(
                ("body", "config", *where, "checkpoint"), f"no checkpoint at {given!r}"
            )
        return path

    def submit(self, run: RunConfig, submission_id: str | None = None) -> tuple[dict, bool]:
        """Store a new pending run; the same ``submission_id`` again returns the first one."""
        if submission_id is not None:
            old = self.store.run_by_submission(submission_id)
            if old is not None:
                if old["config"] not in (run.model_dump(mode="json"), self._resolved(run)):
                    raise Conflict(
                        f"submission_id {submission_id!r} was used for run {old['id']} with "
                        "another config"
                    )
                return old, False
        checked = self.check_run(run)
        run_id = uuid.uuid4().hex[:12]
        out_dir = self.data_dir / run_id
        row = {
            "id": run_id,
            "submission_id": submission_id,
            "name": run.name,
            "state": "pending",
            "config": run.model_dump(mode="json"),
            "out_dir": str(out_dir),
            "progress": {"episodes": 0, "target_episodes": run.episodes},
            "created_at": time.time(),
        }
        if checked != run:
            row["config"] = checked.model_dump(mode="json")
        try:
            self.store.insert_run(row)
        except Exception as exc:  # the same submission_id raced in: return the winner
            if submission_id is not None and (old := self.store.run_by_submission(submission_id)):
                return old, False
            raise exc
        self._add_item(run_id, "state", {"state": "pending"})
        self._wake.set()
        return self.get(run_id), True

    def get(self, run_id: str) -> dict[str, Any]:
        row = self.store.run(run_id)
        if row is None:
            raise NotFound(f"run {run_id!r} not found")
        return row

    def list_runs(
        self, states: Sequence[str] | None, limit: int, offset: int
    ) -> tuple[list[dict[str, Any]], int]:
        return self.store.runs(states=states, limit=limit, offset=offset)

    def stop(self, run_id: str) -> dict[str, Any]:
        import ray

        row = self.get(run_id)
        if row["state"] in FINAL_STATES:
            raise Conflict(f"run {run_id} has already ended ({row['state']})")
        with self._writes:  # the poller admits runs under the same lock
            with self._lock:
                host = self.hosts.get(run_id)
            if host is None:  # pending: it never starts
                self._finish(run_id, "stopped", "stopped before it started")
        if host is not None:
            ray.get(host.stop.remote(), timeout=30)
            self._add_log(run_id, "stop requested")
        self._wake.set()
        return self.get(run_id)

    def scale(self, run_id: str, workers: int) -> dict[str, Any]:
        import ray

        row = self.get(run_id)
        with self._lock:
            host = self.hosts.get(run_id)
            others = sum(v for k, v in self.needs.items() if k != run_id)
        if row["state"] != "running" or host is None:
            raise Conflict(f"run {run_id} is {row['state']}; only a running run can be scaled")
        run = RunConfig.model_validate(row["config"])
        # Room beside the other runs on the cluster (each run's learners and workers).
        most = placeable_workers(run, self.cluster_cpus() - others)
        if not 1 <= workers <= max(1, most):
            raise InvalidInput(
                ("body", "workers"),
                f"workers must be between 1 and {max(1, most)} (the cluster's "
                f"{self.cluster_cpus():g} CPUs beside this run's learners and the other runs), "
                f"got {workers}",
            )
        out = ray.get(host.scale.remote(workers), timeout=30)
        if isinstance(out, str):  # why the run cannot have them
            raise InvalidInput(("body", "workers"), out)
        with self._lock:
            self.needs[run_id] = cpus_needed(run, workers)
        self._add_log(run_id, f"scale to {workers} workers requested")
        return self.get(run_id)

    def cluster_cpus(self) -> float:
        import ray

        try:
            self.cluster = {k: float(v) for k, v in ray.cluster_resources().items()}
        except Exception:  # noqa: BLE001 - keep the last known size while Ray is busy
            pass
        return float(self.cluster.get("CPU", 0.0))

    # -- the poller ---------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stopping.is_set():
            self._poll_once()
            self._wake.wait(self.settings.poll_interval_s)
            self._wake.clear()

    def _poll_once(self) -> None:
        """One round of the poller: admit, poll every host, the evaluations and cross-plays.
        A failed round's error is what ``/healthz`` reports until a round succeeds."""
        try:
            self._admit()
            with self._lock:
                running = list(self.hosts)
            for run_id in running:
                self._poll_run(run_id)
            self._poll_evaluations()
            self._poll_crossplays()
        except Exception as exc:  # never let the poller die (logged below)
            text = f"{type(exc).__name__}: {exc}"
            if self.poll_errors.get("loop") != text:  # once per new error, not every 0.2 s
                logger.exception("a poll round of the control plane failed: %s", text)
            self.poll_errors["loop"] = text
        else:
            if self.poll_errors.pop("loop", None) is not None:
                logger.info("the control plane's poll rounds succeed again")

    def _admit(self) -> None:
        """Start pending runs, oldest first, while the cluster has room for them."""
        pending, _ = self.store.runs(states=["pending"], limit=1000)
        for row in sorted(pending, key=lambda r: r["created_at"]):
            run = RunConfig.model_validate(row["config"])
            need = cpus_needed(run)
            with self._lock:
                busy = sum(self.needs.values())
                full = len(self.hosts) >= self.settings.max_active_runs
            if full or busy + need > self.cluster_cpus() + 1e-9:
                return  # first come, first served: later runs wait behind this one
            with self._writes:  # a stop request waits, or is seen here
                now = self.store.run(row["id"])
                if now is None or now["state"] != "pending":  # stopped meanwhile
                    continue
                self._launch(row["id"], run, Path(row["out_dir"]), int(row["generation"]))

    def _launch(
        self, run_id: str, run: RunConfig, out_dir: Path, generation: int, resume: bool = False
    ) -> None:
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        from services.run_host import RunHost

        # The host writes the run folder: keep it on this node, where downloads read it.
        here = ray.get_runtime_context().get_node_id()
        host = (
            ray.remote(RunHost)
            .options(
                name=self._host_name(run_id, generation),
                namespace=NAMESPACE,
                lifetime="detached",
                num_cpus=0,
                max_concurrency=16,
                scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False),
            )
            .remote(run.model_dump_json(), str(out_dir), resume)
        )
        with self._lock:
            self.hosts[run_id] = host
            self.needs[run_id] = cpus_needed(run)
        logger.info(
            "run %s (%s) %s: host %s, %g Ray CPUs",
            run_id,
            run.name,
            "resumed" if resume else "admitted",
            self._host_name(run_id, generation),
            cpus_needed(run),
            extra=run_extra(run_id),
        )
        row = self.get(run_id)
        fields: dict[str, Any] = {"state": "running", "reason": None}
        if row["started_at"] is None:
            fields["started_at"] = time.time()
        self.store.update_run(run_id, **fields)
        if row["state"] != "running":
            self._add_item(run_id, "state", {"state": "running"})

    def _poll_run(self, run_id: str, final: bool = False) -> None:
        import ray

        with self._lock:
            host = self.hosts.get(run_id)
        if host is None:
            return
        row = self.get(run_id)
        try:
            out = ray.get(host.poll.remote(row["host_cursor"]), timeout=30)
        except ray.exceptions.GetTimeoutError:
            if run_id not in self.poll_errors:
                logger.warning(
                    "run %s: its host did not answer a poll within 30 s",
                    run_id,
                    extra=run_extra(run_id),
                )
            self.poll_errors[run_id] = "its host did not answer within 30 s"
            return
        except ray.exceptions.RayError as exc:
            self._drop_host(run_id)
            self._finish(run_id, "failed", f"its host died ({type(exc).__name__})")
            return
        self.poll_errors.pop(run_id, None)
        items = out.items
        progress = clean(out.status.as_dict())
        cursor = items[-1].seq if items else row["host_cursor"]
        with self._writes:  # item numbers are handed out under this lock (see _add_item)
            view = self._view(run_id)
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
            self.store.append_items(run_id, stored, host_cursor=cursor, progress=progress)
            with self._lock:
                for s, kind, _, data in stored:
                    view.add(s, kind, data)
                self.needs[run_id] = cpus_needed(
                    RunConfig.model_validate(row["config"]),
                    int(progress.get("target_workers") or 1),
                )
        state = out.state
        if out.done and state in HOST_TERMINAL and not (final and state == "suspended"):
            if state == "suspended":  # suspended without a shutdown: resume it at once
                self._drop_host(run_id, kill=True)
                self._resume(self.get(run_id), RunConfig.model_validate(row["config"]))
                return
            self._drop_host(run_id, kill=True)
            self._finish(run_id, state, out.reason, out.detail)

    def _drop_host(self, run_id: str, kill: bool = False) -> None:
        import ray

        with self._lock:
            host = self.hosts.pop(run_id, None)
            self.needs.pop(run_id, None)
            self.poll_errors.pop(run_id, None)  # a run without a host has no poll to fail
        if kill and host is not None:
            try:
                ray.kill(host)
            except Exception:  # noqa: BLE001 - already gone
                pass

    def _finish(
        self, run_id: str, state: str, reason: str | None, detail: str | None = None
    ) -> None:
        """Record the run's end; a failure's traceback (``detail``) goes to the store, the
        run's events and the log."""
        if state == "failed":
            tail = f"\n{detail}" if detail else ""
            logger.error("run %s failed: %s%s", run_id, reason, tail, extra=run_extra(run_id))
        else:
            tail = f": {reason}" if reason else ""
            logger.info("run %s %s%s", run_id, state, tail, extra=run_extra(run_id))
        self.store.update_run(
            run_id, state=state, reason=reason, detail=detail, ended_at=time.time()
        )
        event = {"state": state, "reason": reason, **({"detail": detail} if detail else {})}
        self._add_item(run_id, "state", event)

    # -- items and views ----------------------------------------------------------------------
    def _add_item(self, run_id: str, kind: str, payload: dict[str, Any]) -> None:
        with self._writes:
            view = self._view(run_id)
            seq = view.last_seq + 1
            data = dumps(payload)
            self.store.append_items(run_id, [(seq, kind, None, data)])
            with self._lock:
                view.add(seq, kind, data)

    def _add_log(self, run_id: str, text: str) -> None:
        """A line in the run's events (restarts, scaling, stops), and in the server's log."""
        logger.info("run %s: %s", run_id, text, extra=run_extra(run_id))
        self._add_item(run_id, "log", {"text": text})

    def _view(self, run_id: str) -> RunView:
        """The run's view, read from the store the first time (no item is written meanwhile)."""
        with self._lock:
            view = self.views.get(run_id)
            if view is not None:
                self.views.move_to_end(run_id)
                return view
        with self._writes:
            with self._lock:
                view = self.views.get(run_id)
            if view is not None:  # another reader loaded it while this one waited
                return view
            row = self.store.run(run_id)
            if row is None:
                raise NotFound(f"run {run_id!r} not found")
            view = RunView(window=int(row["config"].get("metrics_window", 100)))
            for seq, kind, _, data in self.store.items(run_id):
                view.add(seq, kind, data)
            with self._lock:
                self.views[run_id] = view
                while len(self.views) > self.views_kept:
                    self.views.popitem(last=False)
            return view

    def events_after(self, run_id: str, after: int) -> tuple[list[tuple[int, str, str]], bool]:
        """Items past ``after``, and whether the run has ended (nothing more will come)."""
        view = self._view(run_id)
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
        for name in names or ():
            if name not in METRICS:
                raise InvalidInput(
                    ("query", "name"), f"unknown metric {name!r}; known: {', '.join(METRICS)}"
                )
        if start is not None and end is not None and start > end:
            raise InvalidInput(("query", "start"), f"start ({start}) must not exceed end ({end})")
        key = (tuple(names or ()), start, end)
        view = self._view(run_id)
        with self._lock:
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
        row = self.get(run_id)
        if row["config"].get("blue", {}).get("kind") != "league":
            raise NotFound(f"run {run_id!r} has no league: its blue team is not a league")
        pool = row["progress"].get("league") or {}
        view = self._view(run_id)
        with self._lock:
            events = list(view.league)
        return {
            "run_id": run_id,
            "episode": pool.get("episode", 0),
            "sampler": pool.get("sampler", row["config"]["blue"].get("sampler")),
            "members": pool.get("members", []),
            "departed": pool.get("departed", []),
            "events": events,
        }

    def latest(self, run_id: str) -> dict[str, Any]:
        view = self._view(run_id)
        with self._lock:
            ep = {k: v[-1] for k, v in view.episodes.items()} if view.episodes["episode"] else None
            tp = (
                {k: v[-1] for k, v in view.throughput.items()}
                if view.throughput["episode"]
                else None
            )
            return {"episode": ep, "throughput": tp}

    # -- files ---------------------------------------------------------------------------------
    def checkpoints(self, run_id: str) -> list[dict[str, Any]]:
        row = self.get(run_id)
        found = run_folder.by_episode(Path(row["out_dir"]))
        return [
            {"name": path.name, "episode": episode, "bytes": path.stat().st_size}
            for episode, path in found.items()
        ]

    def checkpoint_path(self, run_id: str, name: str) -> Path:
        """The file of checkpoint ``name`` of the run: never a path outside its folder."""
        row = self.get(run_id)
        folder = (Path(row["out_dir"]) / run_folder.CHECKPOINTS).resolve()
        if not re.fullmatch(run_folder.NAME_PATTERN[1:-1], name):
            raise NotFound(f"checkpoint names look like ckpt-NNNNNNNN.pt, got {name!r}")
        path = (folder / name).resolve()
        if path.parent != folder or not path.is_file():
            raise NotFound(f"run {run_id} has no checkpoint {name!r}")
        return path

    def replay(self, run_id: str, episode: int, fmt: str) -> Path:
        """A battle flown by the run's teams as of its checkpoint at ``episode``, cached."""
        from envs import replay as rp
        from services.policies import replay_json, run_team_policy

        if fmt not in REPLAY_FORMATS:
            raise InvalidInput(
                ("query", "format"), f"format must be one of {', '.join(REPLAY_FORMATS)}"
            )
        ckpt = self.checkpoint_path(run_id, run_folder.file_name(episode))
        row = self.get(run_id)
        folder = Path(row["out_dir"]) / run_folder.REPLAYS
        path = folder / f"replay-{episode:08d}.{fmt}"
        if path.is_file():
            return path
        run = RunConfig.model_validate(row["config"])
        red = run_team_policy(run, "red", ckpt)
        blue = run_team_policy(run, "blue", ckpt)
        rec = rp.record_battle(run.scenario, red, blue, seed=episode)
        folder.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{secrets.token_hex(4)}.tmp")
        if fmt == "acmi":
            rp.write_acmi(rec, tmp, title=f"{run.name} at episode {episode}")
        elif fmt == "gif":
            rp.write_gif(rec, tmp.with_suffix(".gif"))
            tmp = tmp.with_suffix(".gif")
        else:
            tmp.write_text(dumps(replay_json(rec)), encoding="utf-8")
        tmp.replace(path)
        return path

    # -- evaluations ---------------------------------------------------------------------------
    def submit_evaluation(self, req: EvaluationCreate) -> dict[str, Any]:
        import ray

        from services.policies import evaluate_policies

        specs = [(("body", key), getattr(req, key)) for key in ("policy_a", "policy_b")]
        scenario, (path_a, path_b) = self._scenario_for(specs, req.scenario)
        paths = {"policy_a": path_a, "policy_b": path_b}
        eval_id = uuid.uuid4().hex[:12]
        self.store.insert_job(
            "evaluations",
            {
                "id": eval_id,
                "state": "running",
                "request": req.model_dump(mode="json"),
                "created_at": time.time(),
            },
        )
        task = ray.remote(evaluate_policies).options(num_cpus=self.settings.eval_cpus)
        ref = task.remote(req.model_dump_json(), paths, scenario.model_dump_json())
        with self._lock:
            self.evals[eval_id] = ref
        self._wake.set()
        return self.evaluation(eval_id)

    def _checkpoint_for(
        self, at: tuple[str | int, ...], spec: CheckpointPolicySpec
    ) -> tuple[Path, ScenarioConfig]:
        """The file and scenario of a checkpoint policy; ``at`` locates it in the request."""
        row = self.store.run(spec.run_id)
        if row is None:
            raise InvalidInput((*at, "run_id"), f"run {spec.run_id!r} not found")
        run = RunConfig.model_validate(row["config"])
        team_cfg = run.team(spec.team)
        if team_cfg.kind not in LEARNING_KINDS:
            raise InvalidInput(
                (*at, "team"),
                f"run {spec.run_id}'s {spec.team} team did not learn ({team_cfg.kind}); "
                "pick a team with a learner or a scripted policy",
            )
        ckpts = self.checkpoints(spec.run_id)
        if not ckpts:
            raise InvalidInput((*at, "run_id"), f"run {spec.run_id} has no checkpoint yet")
        name = spec.checkpoint or ckpts[-1]["name"]
        try:
            path = self.checkpoint_path(spec.run_id, name)
        except NotFound as exc:
            raise InvalidInput((*at, "checkpoint"), str(exc)) from None
        return path, run.scenario

    def _scenario_for(
        self, specs: Sequence[tuple[tuple[str | int, ...], Any]], given: ScenarioConfig | None
    ) -> tuple[ScenarioConfig, list[str | None]]:
        """The one scenario the policies play on, and each checkpoint policy's file."""
        paths: list[str | None] = []
        scenarios: list[ScenarioConfig] = []
        for at, spec in specs:
            if isinstance(spec, CheckpointPolicySpec):
                path, scenario = self._checkpoint_for(at, spec)
                paths.append(str(path))
                scenarios.append(scenario)
            else:
                paths.append(None)
        if scenarios and any(s != scenarios[0] for s in scenarios):
            raise InvalidInput(
                (*specs[-1][0], "run_id"), "the checkpoints were trained on different scenarios"
            )
        scenario = scenarios[0] if scenarios else (given or ScenarioConfig())
        if given is not None and scenarios and given != scenario:
            raise InvalidInput(
                ("body", "scenario"),
                "scenario must be left out or equal the checkpoints' scenario",
            )
        return scenario, paths

    def submit_crossplay(self, req: CrossplayCreate) -> dict[str, Any]:
        from services.crossplay import launch_pairs

        specs = [(("body", "policies", k, "policy"), p.policy) for k, p in enumerate(req.policies)]
        scenario, paths = self._scenario_for(specs, req.scenario)
        if scenario.n_red != scenario.n_blue:
            raise InvalidInput(
                ("body", "scenario"),
                f"cross-play needs equal teams (both sides are played), got {scenario.n_red} "
                f"red vs {scenario.n_blue} blue",
            )
        n = len(req.policies)
        job_id = uuid.uuid4().hex[:12]
        total = n * (n - 1) // 2
        self.store.insert_job(
            "crossplays",
            {
                "id": job_id,
                "state": "running",
                "request": req.model_dump(mode="json"),
                "result": {"pairs_done": 0, "pairs_total": total},
                "created_at": time.time(),
            },
        )
        refs = launch_pairs(
            list(req.policies),
            paths,
            scenario,
            req.episodes,
            list(req.seeds),
            self.settings.eval_cpus,
        )
        with self._lock:
            self.crossplays[job_id] = (req, refs, {})
        self._wake.set()
        return self.crossplay(job_id)

    def crossplay(self, job_id: str) -> dict[str, Any]:
        row = self.store.job("crossplays", job_id)
        if row is None:
            raise NotFound(f"cross-play {job_id!r} not found")
        return row

    def _poll_crossplays(self) -> None:
        import ray

        from services.crossplay import report

        with self._lock:
            jobs = dict(self.crossplays)
        for job_id, (req, refs, done) in jobs.items():
            waiting = {ref: pair for pair, ref in refs.items() if pair not in done}
            ready, _ = ray.wait(list(waiting), num_returns=len(waiting), timeout=0)
            try:
                for ref in ready:
                    done[waiting[ref]] = ray.get(ref)
                if len(done) < len(refs):
                    if ready:
                        self.store.update_job(
                            "crossplays",
                            job_id,
                            result={"pairs_done": len(done), "pairs_total": len(refs)},
                        )
                    continue
                result = {"pairs_done": len(done), "pairs_total": len(refs), **report(req, done)}
                self.store.update_job(
                    "crossplays",
                    job_id,
                    state="succeeded",
                    result=clean(result),
                    ended_at=time.time(),
                )
            except Exception as exc:  # noqa: BLE001 - a failed pair fails the table
                cause = getattr(exc, "cause", None) or exc
                for ref in refs.values():
                    ray.cancel(ref)
                self.store.update_job(
                    "crossplays",
                    job_id,
                    state="failed",
                    reason=f"{type(cause).__name__}: {cause}",
                    ended_at=time.time(),
                )
            with self._lock:
                self.crossplays.pop(job_id, None)

    def evaluation(self, eval_id: str) -> dict[str, Any]:
        row = self.store.job("evaluations", eval_id)
        if row is None:
            raise NotFound(f"evaluation {eval_id!r} not found")
        return row

    def _poll_evaluations(self) -> None:
        import ray

        with self._lock:
            refs = dict(self.evals)
        if not refs:
            return
        ready, _ = ray.wait(list(refs.values()), num_returns=len(refs), timeout=0)
        done = {ref: eid for eid, ref in refs.items() if ref in ready}
        for ref, eval_id in done.items():
            try:
                result = ray.get(ref)
                self.store.update_job(
                    "evaluations",
                    eval_id,
                    state="succeeded",
                    result=clean(result),
                    ended_at=time.time(),
                )
            except Exception as exc:  # noqa: BLE001 - the task's error is the reason
                cause = getattr(exc, "cause", None) or exc
                self.store.update_job(
                    "evaluations",
                    eval_id,
                    state="failed",
                    reason=f"{type(cause).__name__}: {cause}",
                    ended_at=time.time(),
                )
            with self._lock:
                self.evals.pop(eval_id, None)

    # -- monitoring ----------------------------------------------------------------------------
    def counts(self) -> dict[str, int]:
        return {s: self.store.runs(states=[s], limit=0)[1] for s in STATES}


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
