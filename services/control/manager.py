"""The run manager: the control plane's logic, with no HTTP in it.

    manager = RunManager(settings, Store(settings.database)); manager.start()
    run = manager.submit(config, submission_id="nightly-7")    # pending, then running
    manager.scale(run["id"], 3); manager.stop(run["id"])

It keeps every run in the store and drives each running one through its host, a detached
Ray actor (``services.runtime.run_host.RunHost``) that holds the run's coordinator.  A poller thread
admits pending runs when the cluster has room, pulls each host's new items (episodes,
throughput rows, logs) every ``poll_interval_s``, stores them with the run's progress in one
transaction and appends them to the run's in-memory view that the HTTP handlers read
(metrics history, Server-Sent Events).  The manager is never on the data path: transitions
and weights go between workers, replay and learners only.

The manager does the runs' life cycle (admission, hosts, polling, stops, scaling, restarts);
its parts in this package do the rest: ``views`` (``run_views``: items, metrics, event feeds),
``files`` (``run_files``: checkpoints, replays) and ``jobs`` (``jobs``: evaluations, cross-play
tables).  The routes call these, never the store.

Restarts: with a Ray address, hosts outlive the control plane and are found again by name
(``run-<id>-<generation>``), resuming the feed after the last stored item.  With the embedded
Ray, shutdown suspends every run with a final checkpoint; at the next start each is resumed
from its latest checkpoint by a new host (episodes stored past that checkpoint, if the
control plane died without suspending, are dropped: the resumed run plays them again).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import run_folder
from agents.run_config import RunConfig
from services.control.admission import check_run, same_submission
from services.control.errors import Conflict, InvalidInput, NotFound
from services.control.hosts import find_host, host_name, launch_host, suspend_all
from services.control.jobs import Jobs
from services.control.lease import PollLease
from services.control.run_files import RunFiles
from services.control.run_views import FINAL_STATES, RunViews, clean
from services.control.settings import ServiceSettings
from services.control.store import RunRecord, Store
from services.logs import run_extra
from services.runtime.coordinator import cpus_needed, placeable_workers
from services.runtime.run_host import TERMINAL as HOST_TERMINAL

logger = logging.getLogger(__name__)


class RunManager:
    """The runs' life cycle: admission, hosts, polling, stops, scaling and restarts."""

    def __init__(self, settings: ServiceSettings, store: Store) -> None:
        self.settings = settings
        self.store = store
        self.data_dir = settings.data_dir.resolve()
        self.embedded = settings.resolved_ray_address is None
        self.hosts: dict[str, Any] = {}  # run id -> host actor handle (running runs)
        self.needs: dict[str, float] = {}  # run id -> Ray CPUs it reserves
        self.cluster: dict[str, float] = {}
        self.poll_errors: dict[str, str] = {}
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.started = False
        # The parts: items and views (whose ``writes`` lock also orders admission against
        # stops), files, jobs.  ``_lock`` guards the maps above only and is taken last.
        self.views = RunViews(store)
        self.files = RunFiles(store)
        self.jobs = Jobs(settings, store, self.files, self._wake)
        self.lease = PollLease(store)  # held: this replica polls the hosts (services.control.lease)
        self._lock = threading.RLock()

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Connect to Ray, reattach to or resume the runs left running, start polling."""
        from services.runtime.ray_runtime import ensure_ray

        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.cluster = ensure_ray(self.settings.resolved_ray_address)
        if self.lease.renew():  # no other replica polls: this one takes the runs over
            self._take_over()
            self.jobs.fail_interrupted()
        self._thread = threading.Thread(target=self._loop, name="run-poller", daemon=True)
        self._thread.start()
        self.started = True

    def shutdown(self, timeout: float = 120.0) -> None:
        """Stop polling; with the embedded Ray, suspend every run with a final checkpoint."""
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        if self.embedded and self.hosts:
            with self._lock:
                hosts = dict(self.hosts)
            suspend_all(hosts, timeout)
            for run_id in hosts:
                self._poll_run(run_id, final=True)
        self.lease.release()
        self.started = False

    def _take_over(self) -> None:
        """Now the poller: reattach to (or resume) every run the store says is running."""
        with self._lock:
            self.hosts.clear()
            self.needs.clear()
        rows, _ = self.store.runs(states=["running"], limit=1_000_000)
        for row in sorted(rows, key=lambda r: r.created_at):
            self._recover(row)

    def _recover(self, row: RunRecord) -> None:
        """A run the store says is running: find its host, or resume it from its checkpoint."""
        host = find_host(row.id, row.generation)
        run = RunConfig.model_validate(row.config)
        if host is not None:
            self._add_log(row.id, "control plane restarted: reattached to the running run")
            with self._lock:
                self.hosts[row.id] = host
                self.needs[row.id] = cpus_needed(
                    run, row.progress.get("target_workers", run.distributed.workers)
                )
            return
        self._resume(row, run)

    def _resume(self, row: RunRecord, run: RunConfig) -> None:
        out_dir = Path(row.out_dir)
        kept = max(run_folder.by_episode(out_dir), default=0)
        dropped = self.store.drop_episodes_after(row.id, kept)
        self.views.forget(row.id)
        text = f"control plane restarted: resumed from the checkpoint at episode {kept}"
        if dropped:
            text += f" ({dropped} later episodes will be played again)"
        self._add_log(row.id, text)
        generation = int(row.generation) + 1
        self.store.update_run(row.id, generation=generation, host_cursor=0)
        self._launch(row.id, run, out_dir, generation, resume=True)

    # -- submitting and controlling runs ------------------------------------------------------
    def submit(
        self, run: RunConfig, submission_id: str | None = None, owner: str | None = None
    ) -> tuple[RunRecord, bool]:
        """Store a new pending run of ``owner``; a ``submission_id`` again returns the first."""
        if submission_id is not None:
            old = self.store.run_by_submission(submission_id)
            if old is not None:
                return same_submission(old, run, self.data_dir), False
        checked = check_run(run, self.data_dir, self.cluster_cpus())
        run_id = uuid.uuid4().hex[:12]
        out_dir = self.data_dir / run_id
        record = RunRecord(
            id=run_id,
            submission_id=submission_id,
            name=run.name,
            state="pending",
            config=checked.model_dump(mode="json"),
            out_dir=str(out_dir),
            progress={"episodes": 0, "target_episodes": run.episodes},
            created_at=time.time(),
            owner=owner,
        )
        try:
            self.store.insert_run(record)
        except Exception as exc:  # the same submission_id raced in: return the winner
            if submission_id is not None and (old := self.store.run_by_submission(submission_id)):
                return old, False
            raise exc
        self.views.add(run_id, "state", {"state": "pending"})
        self._wake.set()
        return self.get(run_id), True

    def get(self, run_id: str) -> RunRecord:
        """A run's stored row (404 when unknown)."""
        row = self.store.run(run_id)
        if row is None:
            raise NotFound(f"run {run_id!r} not found")
        return row

    def list_runs(
        self, states: Sequence[str] | None, limit: int, offset: int
    ) -> tuple[list[RunRecord], int]:
        """One page of runs, newest first, optionally only some states; with the total count."""
        return self.store.runs(states=states, limit=limit, offset=offset)

    def stop(self, run_id: str) -> RunRecord:
        """Ask a run to stop (a queued one ends at once); 409 when it has already ended."""
        import ray

        row = self.get(run_id)
        if row.state in FINAL_STATES:
            raise Conflict(f"run {run_id} has already ended ({row.state})")
        with self.views.writes:  # the poller admits runs under the same lock
            host = self._host_of(row)
            if host is None:  # pending: it never starts
                self._finish(run_id, "stopped", "stopped before it started")
        if host is not None:
            ray.get(host.stop.remote(), timeout=30)
            self._add_log(run_id, "stop requested")
        self._wake.set()
        return self.get(run_id)

    def scale(self, run_id: str, workers: int) -> RunRecord:
        """Set a running run's rollout workers; refused beyond what the cluster can place."""
        import ray

        row = self.get(run_id)
        host = self._host_of(row)
        with self._lock:
            others = sum(v for k, v in self.needs.items() if k != run_id)
        if row.state != "running" or host is None:
            raise Conflict(f"run {run_id} is {row.state}; only a running run can be scaled")
        run = RunConfig.model_validate(row.config)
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
        """The cluster's CPUs now (the last known count while Ray does not answer)."""
        import ray

        try:
            self.cluster = {k: float(v) for k, v in ray.cluster_resources().items()}
        except Exception:  # noqa: BLE001 - keep the last known size while Ray is busy
            pass
        return float(self.cluster.get("CPU", 0.0))

    # -- the poller ---------------------------------------------------------------------------
    def _host_of(self, row: RunRecord) -> Any | None:
        """A run's host: this poller's handle, else (a replica that does not poll) by name."""
        with self._lock:
            host = self.hosts.get(row.id)
        if host is None and row.state == "running" and not self.lease.held:
            host = find_host(row.id, row.generation)
        return host

    def _loop(self) -> None:
        while not self._stopping.is_set():
            held = self.lease.held
            if self.lease.renew():
                if not held:  # the polling replica is gone: this one takes over
                    self._take_over()
                self._poll_once()
            else:  # another replica polls: keep the views and this replica's jobs current
                self._follow()
            self._wake.wait(self.settings.poll_interval_s)
            self._wake.clear()

    def _follow(self) -> None:
        with self._lock:
            self.hosts.clear()  # a poller that lost its lease lets go of the hosts
        try:
            self.views.follow()
            self.jobs.poll()
        except Exception:  # a replica that does not poll retries next round (logged)
            logger.exception("following the store failed")

    def _poll_once(self) -> None:
        """One round of the poller: admit, poll every host, the evaluations and cross-plays.
        A failed round's error is what ``/healthz`` reports until a round succeeds."""
        try:
            self._admit()
            with self._lock:
                running = list(self.hosts)
            for run_id in running:
                self._poll_run(run_id)
            self.jobs.poll()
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
        for row in sorted(pending, key=lambda r: r.created_at):
            run = RunConfig.model_validate(row.config)
            need = cpus_needed(run)
            with self._lock:
                busy = sum(self.needs.values())
                full = len(self.hosts) >= self.settings.max_active_runs
            if full or busy + need > self.cluster_cpus() + 1e-9:
                return  # first come, first served: later runs wait behind this one
            with self.views.writes:  # a stop request waits, or is seen here
                now = self.store.run(row.id)
                if now is None or now.state != "pending":  # stopped meanwhile
                    continue
                self._launch(row.id, run, Path(row.out_dir), int(row.generation))

    def _launch(
        self, run_id: str, run: RunConfig, out_dir: Path, generation: int, resume: bool = False
    ) -> None:
        host = launch_host(run_id, generation, run.model_dump_json(), out_dir, resume)
        with self._lock:
            self.hosts[run_id] = host
            self.needs[run_id] = cpus_needed(run)
        logger.info(
            "run %s (%s) %s: host %s, %g Ray CPUs",
            run_id,
            run.name,
            "resumed" if resume else "admitted",
            host_name(run_id, generation),
            cpus_needed(run),
            extra=run_extra(run_id),
        )
        row = self.get(run_id)
        fields: dict[str, Any] = {"state": "running", "reason": None}
        if row.started_at is None:
            fields["started_at"] = time.time()
        self.store.update_run(run_id, **fields)
        if row.state != "running":
            self.views.add(run_id, "state", {"state": "running"})

    def _poll_run(self, run_id: str, final: bool = False) -> None:
        import ray

        with self._lock:
            host = self.hosts.get(run_id)
        if host is None:
            return
        row = self.get(run_id)
        try:
            out = ray.get(host.poll.remote(row.host_cursor), timeout=30)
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
        cursor = items[-1].seq if items else row.host_cursor
        self.views.append_host_items(run_id, items, cursor, progress)
        with self._lock:
            self.needs[run_id] = cpus_needed(
                RunConfig.model_validate(row.config),
                int(progress.get("target_workers") or 1),
            )
        state = out.state
        if out.done and state in HOST_TERMINAL and not (final and state == "suspended"):
            if state == "suspended":  # suspended without a shutdown: resume it at once
                self._drop_host(run_id, kill=True)
                self._resume(self.get(run_id), RunConfig.model_validate(row.config))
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
        self.views.add(run_id, "state", event)

    def _add_log(self, run_id: str, text: str) -> None:
        """A line in the run's events (restarts, scaling, stops), and in the server's log."""
        logger.info("run %s: %s", run_id, text, extra=run_extra(run_id))
        self.views.add(run_id, "log", {"text": text})
