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
its parts in this package do the rest: ``poller`` (``poller``: the thread and its rounds),
``hosts`` (``hosts.HostTable``: the hosts this replica drives and the CPUs they reserve),
``views`` (``run_views``: run rows, items, metrics, event feeds), ``files`` (``run_files``:
checkpoints, replays) and ``jobs`` (``jobs``: evaluations, cross-play tables).  The routes
call these, never the store.

Restarts: with a Ray address, hosts outlive the control plane and are found again by name
(``run-<id>-<generation>``), resuming the feed after the last stored item.  With the embedded
Ray, shutdown suspends every run with a final checkpoint; at the next start each is resumed
from its latest checkpoint by a new host (episodes stored past that checkpoint, if the
control plane died without suspending, are dropped: the resumed run plays them again).
"""

from __future__ import annotations

import logging
import time
import uuid
from pathlib import Path
from typing import Any

from agents import run_folder
from agents.run_config import RunConfig
from services.control.admission import check_run, same_submission
from services.control.errors import Conflict, InvalidInput, NotFound
from services.control.hosts import HostTable, find_host, host_name, launch_host, suspend_all
from services.control.jobs import Jobs
from services.control.lease import PollLease
from services.control.poller import PollLoop
from services.control.run_files import RunFiles
from services.control.run_views import FINAL_STATES, RunViews, clean
from services.control.settings import ServiceSettings
from services.control.store import RunRecord, Store
from services.logs import run_extra
from services.runtime.coordinator import cpus_needed, placeable_workers
from services.runtime.run_host import TERMINAL as HOST_TERMINAL

logger = logging.getLogger(__name__)
# Why this replica drives the running runs now, as their log says.
RESTARTED = "control plane restarted"
TAKEN_OVER = "the polling replica is gone, another took over"


class RunManager:
    """The runs' life cycle: admission, hosts, polling, stops, scaling and restarts."""

    def __init__(self, settings: ServiceSettings, store: Store) -> None:
        self.settings = settings
        self.store = store
        self.data_dir = settings.data_dir.resolve()
        self.embedded = settings.resolved_ray_address is None
        self.hosts = HostTable()  # the running runs' hosts this replica drives
        self.cluster: dict[str, float] = {}
        self.lease = PollLease(store)  # held: this replica polls the hosts (services.control.lease)
        self.poller = PollLoop(
            settings.poll_interval_s,
            self.lease,
            poll_round=self._poll_round,
            take_over=lambda: self._take_over(TAKEN_OVER),
            follow=self._follow,
        )
        self.poll_errors = self.poller.errors  # what /healthz reports
        self.started = False
        # The parts (the views' ``writes`` lock also orders admission against stops):
        self.views = RunViews(store)
        self.files = RunFiles(store)
        self.jobs = Jobs(settings, store, self.files, self.poller.wake)

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Connect to Ray, reattach to or resume the runs left running, start polling."""
        from services.runtime.ray_runtime import ensure_ray

        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.cluster = ensure_ray(self.settings.resolved_ray_address)
        if self.settings.max_active_runs == 0:
            logger.warning("max_active_runs is 0: admission is paused, new runs wait as pending")
        if self.lease.renew():  # no other replica polls: this one takes the runs over
            self._take_over()
            self.jobs.fail_interrupted()
        self.poller.start()
        self.started = True

    def shutdown(self, timeout: float = 120.0) -> None:
        """Stop polling; with the embedded Ray, suspend every run with a final checkpoint."""
        self.poller.stop()
        hosts = self.hosts.all()
        if self.embedded and hosts:
            suspend_all(hosts, timeout)
            for run_id in hosts:
                self._poll_run(run_id, final=True)
        self.lease.release()
        self.started = False

    def _take_over(self, why: str = RESTARTED) -> None:
        """Now the poller: reattach to (or resume) every run the store says is running."""
        self.hosts.clear()
        rows, _ = self.store.runs(states=["running"], limit=1_000_000)
        for row in sorted(rows, key=lambda r: r.created_at):
            self._recover(row, why)

    def _recover(self, row: RunRecord, why: str) -> None:
        """A run the store says is running: find its host, or resume it from its checkpoint."""
        host = find_host(row.id, row.generation)
        run = RunConfig.model_validate(row.config)
        if host is not None:
            self._add_log(row.id, f"{why}: reattached to the running run")
            workers = row.progress.get("target_workers", run.distributed.workers)
            self.hosts.add(row.id, host, cpus_needed(run, workers))
            return
        self._resume(row, run, why)

    def _resume(self, row: RunRecord, run: RunConfig, why: str) -> None:
        out_dir = Path(row.out_dir)
        kept = max(run_folder.by_episode(out_dir), default=0)
        dropped = self.store.drop_episodes_after(row.id, kept)
        self.views.forget(row.id)
        text = f"{why}: resumed from the checkpoint at episode {kept}"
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
        self.poller.wake.set()
        return self.get(run_id), True

    def get(self, run_id: str) -> RunRecord:
        """A run's stored row (404 when unknown)."""
        row = self.store.run(run_id)
        if row is None:
            raise NotFound(f"run {run_id!r} not found")
        return row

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
        self.poller.wake.set()
        return self.get(run_id)

    def scale(self, run_id: str, workers: int) -> RunRecord:
        """Set a running run's rollout workers; refused beyond what the cluster can place."""
        import ray

        row = self.get(run_id)
        host = self._host_of(row)
        others = self.hosts.reserved(besides=run_id)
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
        self.hosts.reserve(run_id, cpus_needed(run, workers))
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
        host = self.hosts.get(row.id)
        if host is None and row.state == "running" and not self.lease.held:
            host = find_host(row.id, row.generation)
        return host

    def _follow(self) -> None:
        """A replica without the poll lease: the views and its own jobs, from the store."""
        self.hosts.clear()  # a poller that lost its lease lets go of the hosts
        self.views.follow()
        self.jobs.poll()

    def _poll_round(self) -> None:
        """One round of the poller: admit, poll every host, the evaluations and cross-plays."""
        self._admit()
        for run_id in self.hosts.all():
            self._poll_run(run_id)
        self.jobs.poll()

    def _admit(self) -> None:
        """Start pending runs, oldest first, while the cluster has room for them."""
        pending, _ = self.store.runs(states=["pending"], limit=1000)
        for row in sorted(pending, key=lambda r: r.created_at):
            run = RunConfig.model_validate(row.config)
            need = cpus_needed(run)
            busy = self.hosts.reserved()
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
        self.hosts.add(run_id, host, cpus_needed(run))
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
        workers = int(progress.get("target_workers") or 1)
        self.hosts.reserve(run_id, cpus_needed(RunConfig.model_validate(row.config), workers))
        state = out.state
        if out.done and state in HOST_TERMINAL and not (final and state == "suspended"):
            if state == "suspended":  # suspended without a shutdown: resume it at once
                self._drop_host(run_id, kill=True)
                again = "its host suspended without a shutdown"
                self._resume(self.get(run_id), RunConfig.model_validate(row.config), again)
                return
            self._drop_host(run_id, kill=True)
            self._finish(run_id, state, out.reason, out.detail)

    def _drop_host(self, run_id: str, kill: bool = False) -> None:
        self.hosts.drop(run_id, kill)
        self.poll_errors.pop(run_id, None)  # a run without a host has no poll to fail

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
