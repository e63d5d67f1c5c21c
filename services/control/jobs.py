"""Evaluations and cross-play tables: Ray tasks the control plane starts and collects.

    jobs = Jobs(settings, store, files, wake)
    job = jobs.submit_evaluation(request)     # stored as running; the task starts on Ray
    jobs.poll()                                # the poller: store the results that are ready

A job's request and result are rows of the store's ``evaluations`` and ``crossplays``
tables; the tasks in flight are held here.  Jobs that were running when the control plane
stopped died with it and are marked failed at start (``fail_interrupted``).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.run_config import LEARNING_KINDS, RunConfig
from envs.config import ScenarioConfig
from services.control.errors import InvalidInput, NotFound
from services.control.run_files import RunFiles
from services.control.run_views import clean
from services.control.settings import ServiceSettings
from services.control.store import JOBS, JobRecord, Store
from services.jobs.crossplay import CrossplayCreate
from services.jobs.policies import CheckpointPolicySpec, EvaluationCreate

logger = logging.getLogger(__name__)


class Jobs:
    """The evaluations and cross-play tables of the control plane."""

    def __init__(
        self, settings: ServiceSettings, store: Store, files: RunFiles, wake: threading.Event
    ) -> None:
        self.settings = settings
        self.store = store
        self.files = files
        self._wake = wake  # set on a submission: the poller looks at once
        self._lock = threading.Lock()
        self.evals: dict[str, Any] = {}  # evaluation id -> ObjectRef of its task
        # cross-play id -> (request, pair -> ObjectRef, pair -> result so far)
        self.crossplays: dict[str, tuple[Any, dict[Any, Any], dict[Any, Any]]] = {}

    def fail_interrupted(self) -> None:
        """Mark the jobs a previous control plane left running as failed (their tasks died)."""
        for table in JOBS:
            jobs, _ = self.store.jobs(table, states=["running"], limit=1_000_000)
            for job in jobs:
                self.store.update_job(
                    table,
                    job.id,
                    state="failed",
                    reason="the control plane restarted while it ran",
                )

    def page(self, table: str, limit: int, offset: int) -> tuple[list[JobRecord], int]:
        """A page of ``table``'s jobs, newest first, and how many there are."""
        return self.store.jobs(table, limit=limit, offset=offset)

    def poll(self) -> None:
        """Store the results of the tasks that have finished."""
        self._poll_evaluations()
        self._poll_crossplays()

    def submit_evaluation(self, req: EvaluationCreate) -> JobRecord:
        """Store an evaluation as running and start its Ray task; its row."""
        import ray

        from services.jobs.policies import evaluate_policies

        specs = [(("body", key), getattr(req, key)) for key in ("policy_a", "policy_b")]
        scenario, (path_a, path_b) = self._scenario_for(specs, req.scenario)
        paths = {"policy_a": path_a, "policy_b": path_b}
        eval_id = uuid.uuid4().hex[:12]
        self.store.insert_job(
            "evaluations",
            JobRecord(
                id=eval_id,
                state="running",
                request=req.model_dump(mode="json"),
                created_at=time.time(),
            ),
        )
        task = ray.remote(evaluate_policies).options(num_cpus=self.settings.eval_cpus)
        ref = task.remote(req.model_dump_json(), paths, scenario.model_dump_json())
        with self._lock:
            self.evals[eval_id] = ref
        self._wake.set()
        return self.evaluation(eval_id)

    def evaluation(self, eval_id: str) -> JobRecord:
        """An evaluation's row (404 when unknown)."""
        row = self.store.job("evaluations", eval_id)
        if row is None:
            raise NotFound(f"evaluation {eval_id!r} not found")
        return row

    def _checkpoint_for(
        self, at: tuple[str | int, ...], spec: CheckpointPolicySpec
    ) -> tuple[Path, ScenarioConfig]:
        """The file and scenario of a checkpoint policy; ``at`` locates it in the request."""
        row = self.store.run(spec.run_id)
        if row is None:
            raise InvalidInput((*at, "run_id"), f"run {spec.run_id!r} not found")
        run = RunConfig.model_validate(row.config)
        team_cfg = run.team(spec.team)
        if team_cfg.kind not in LEARNING_KINDS:
            raise InvalidInput(
                (*at, "team"),
                f"run {spec.run_id}'s {spec.team} team did not learn ({team_cfg.kind}); "
                "pick a team with a learner or a scripted policy",
            )
        ckpts = self.files.checkpoints(spec.run_id)
        if not ckpts:
            raise InvalidInput((*at, "run_id"), f"run {spec.run_id} has no checkpoint yet")
        name = spec.checkpoint or ckpts[-1]["name"]
        try:
            path = self.files.checkpoint_path(spec.run_id, name)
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

    def submit_crossplay(self, req: CrossplayCreate) -> JobRecord:
        """Store a cross-play table as running and start its pairs on Ray; its row."""
        from services.jobs.crossplay import launch_pairs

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
            JobRecord(
                id=job_id,
                state="running",
                request=req.model_dump(mode="json"),
                result={"pairs_done": 0, "pairs_total": total},
                created_at=time.time(),
            ),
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

    def crossplay(self, job_id: str) -> JobRecord:
        """A cross-play job's row (404 when unknown)."""
        row = self.store.job("crossplays", job_id)
        if row is None:
            raise NotFound(f"cross-play {job_id!r} not found")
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
                self._end("evaluations", eval_id, result=clean(result))
            except Exception as exc:  # noqa: BLE001 - the task's error is the reason
                self._end("evaluations", eval_id, error=exc)
            with self._lock:
                self.evals.pop(eval_id, None)

    def _poll_crossplays(self) -> None:
        import ray

        from services.jobs.crossplay import report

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
                self._end("crossplays", job_id, result=clean(result))
            except Exception as exc:  # noqa: BLE001 - a failed pair fails the table
                for ref in refs.values():
                    ray.cancel(ref)
                self._end("crossplays", job_id, error=exc)
            with self._lock:
                self.crossplays.pop(job_id, None)

    def _end(
        self,
        table: str,
        job_id: str,
        result: dict[str, Any] | None = None,
        error: Exception | None = None,
    ) -> None:
        """Store a job's end: its result, or (logged) the error its task raised."""
        if error is None:
            self.store.update_job(
                table, job_id, state="succeeded", result=result, ended_at=time.time()
            )
            return
        cause = getattr(error, "cause", None) or error  # a Ray task error wraps the task's
        reason = f"{type(cause).__name__}: {cause}"
        logger.warning("%s %s failed: %s", table, job_id, reason)
        self.store.update_job(table, job_id, state="failed", reason=reason, ended_at=time.time())
