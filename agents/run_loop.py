"""What a run does around its learners, written once for both ways of driving it.

    book = RunBook(run_config, out_dir)
    book.begin()                                   # config.json
    book.add_steps(n); book.add_episode(result)     # as battles are stepped and finish
    if book.checkpoint_due(): book.save(teams, extra)
    book.finish(book.result(updates=...))           # figures and summary.json

The single-process trainer (``agents.trainer.LocalTrainer``) and the Ray coordinator
(``services.runtime.coordinator.RunCoordinator``) each drive a ``RunBook``: it owns the
episode log (numbering, the moving win-rate window, ``metrics.csv``), the environment-step
count, the learners' latest metrics, the run's events and why it stopped, the checkpoint
schedule, the checkpoint payload and its restore, retention, the end-of-run figures and the
result.  What differs between the two drivers is only what they add to a checkpoint
(``extra``): the single-process trainer its battles, random streams and replay for an exact
resume, the coordinator its worker ids and weight versions.

Checkpoint files and their names belong to ``agents.checkpoint``; this module decides when
one is written and what goes in it.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from agents import checkpoint, run_folder
from agents.metrics import EpisodeLog, EpisodeRecord
from agents.plots import run_figures
from agents.rollout import TEAMS, EpisodeResult
from agents.run_config import RunConfig
from agents.tensorboard_log import TensorBoardLog

# Fields a resumed run may change: a run can be extended, or resumed with more workers.
RESUMABLE = ("episodes", "distributed", "keep_checkpoints", "keep_checkpoint_every")


@dataclass
class RunResult:
    """What a finished run reports, however it was trained (the Ray-only fields stay empty
    for a single-process run)."""

    episodes: int
    env_steps: int
    updates: dict[str, int]
    win_rates: dict[str, float]
    stopped_reason: str | None = None
    wall_s: float = 0.0
    history: list[EpisodeRecord] = field(default_factory=list)
    events: list[str] = field(default_factory=list)
    # -- the Ray pipeline --------------------------------------------------------------
    episodes_by_worker: dict[int, int] = field(default_factory=dict)
    worker_nodes: dict[int, str] = field(default_factory=dict)
    # team -> node_id, the GPUs Ray asked for and assigned, and the device it trains on
    learner_placement: dict[str, dict[str, Any]] = field(default_factory=dict)
    policy_lag: dict[str, float] = field(default_factory=dict)
    learner_time: dict[str, dict[str, float]] = field(default_factory=dict)
    worker_time: dict[str, float] = field(default_factory=dict)
    samples_per_insert: dict[str, dict[str, float]] = field(default_factory=dict)
    # on-policy teams: segments consumed and dropped as too stale (team -> count)
    segments: dict[str, dict[str, int]] = field(default_factory=dict)


class RunBook:
    def __init__(self, run: RunConfig, out_dir: str | Path | None = None) -> None:
        self.run = run
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.log = EpisodeLog(run.episodes, run.metrics_window, self.out_dir)
        self.board = TensorBoardLog(self.out_dir, run.episodes) if self.out_dir else None
        self.env_steps = 0
        self.last_metrics: dict[str, dict[str, float]] = {t: {} for t in TEAMS}
        self.events: list[str] = []
        self.stopped_reason: str | None = None
        self.next_checkpoint = self._next_checkpoint_at()
        self.t0 = time.perf_counter()
        self.wall_before = 0.0  # training seconds of the run before its last resume

    @property
    def wall_s(self) -> float:
        """Wall-clock seconds the run has trained, over all its resumes."""
        return self.wall_before + time.perf_counter() - self.t0

    # -- the run as it goes -----------------------------------------------------------
    @property
    def episodes(self) -> int:
        return self.log.episodes

    @property
    def done(self) -> bool:
        """The episode budget is reached or the run was stopped."""
        return self.log.full or self.stopped_reason is not None

    def begin(self) -> None:
        """Write the fully resolved configuration into the run folder."""
        if self.out_dir is not None:
            write_config(self.out_dir, self.run)

    def add_steps(self, steps: int) -> None:
        self.env_steps += int(steps)

    def add_episode(self, episode: EpisodeResult) -> EpisodeRecord | None:
        """Number a finished episode into the log (None once the budget is full)."""
        record = self.log.add(episode, self.env_steps, self.last_metrics)
        if record is not None and self.board is not None:
            self.board.episode(self.log, self.last_metrics)
        return record

    def add_throughput(self, row: dict[str, float]) -> None:
        """A Ray run's throughput row into the TensorBoard files (the CSV is the meter's)."""
        if self.board is not None:
            self.board.throughput(row)

    def stop(self, reason: str) -> None:
        """Stop at the next chance; the first reason given is the one kept."""
        self.stopped_reason = self.stopped_reason or reason

    # -- checkpoints --------------------------------------------------------------------
    def _next_checkpoint_at(self) -> int | None:
        every = self.run.checkpoint_every
        return None if every == 0 else (self.log.episodes // every + 1) * every

    def checkpoint_due(self) -> bool:
        return (
            self.out_dir is not None
            and self.next_checkpoint is not None
            and self.log.episodes >= self.next_checkpoint
        )

    def payload(
        self, teams: dict[str, dict[str, Any] | None], extra: dict[str, Any]
    ) -> dict[str, Any]:
        """A checkpoint: the run's config and progress, each team's learner state (None for
        teams that do not learn) and the driver's ``extra`` entries."""
        history = list(self.log.history)
        return {
            "run_config": json.dumps(self.run.model_dump(mode="json")),
            "episodes": len(history),
            "env_steps": self.env_steps,
            "teams": {t: teams.get(t) for t in TEAMS},
            "recent": [list(x) for x in self.log.recent],
            "history": json.dumps([asdict(r) for r in history]),
            "last_metrics": json.dumps(self.last_metrics),
            "events": json.dumps(self.events),
            "wall_s": self.wall_s,  # for time-to-strength curves of the run's checkpoints
            **extra,
        }

    def save(self, teams: dict[str, dict[str, Any] | None], extra: dict[str, Any]) -> Path:
        """Write a checkpoint named by its episode count, prune by the retention options and
        schedule the next one."""
        assert self.out_dir is not None
        payload = self.payload(teams, extra)
        path = run_folder.path_for(self.out_dir, payload["episodes"])
        checkpoint.save(payload, path)
        checkpoint.prune(path.parent, self.run.keep_checkpoints, self.run.keep_checkpoint_every)
        self.next_checkpoint = self._next_checkpoint_at()
        if self.board is not None:
            self.board.point(self.log, self.last_metrics)
            self.board.flush()
        return path

    def restore(self, payload: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """Continue from a checkpoint of this run (refused for another run's); returns the
        learning teams' saved states.  The driver restores its own ``extra`` entries."""
        check_resumable(payload, self.run)
        self.env_steps = int(payload["env_steps"])
        history = [EpisodeRecord(**r) for r in json.loads(payload["history"])]
        if len(history) != int(payload["episodes"]):
            raise ValueError(
                f"checkpoint holds {len(history)} episode records for {payload['episodes']} "
                "episodes: it is damaged"
            )
        self.log.restore(history, (tuple(x) for x in payload["recent"]))
        if self.board is not None:
            self.board.resume_after(len(history))
        self.last_metrics = json.loads(payload["last_metrics"])
        legacy = json.loads(payload.get("distributed", "{}")).get("events", [])
        self.events = list(json.loads(payload["events"]) if "events" in payload else legacy)
        self.next_checkpoint = self._next_checkpoint_at()
        self.wall_before = float(payload.get("wall_s", 0.0))
        self.t0 = time.perf_counter()
        return {t: s for t, s in payload["teams"].items() if s is not None}

    # -- the end ------------------------------------------------------------------------
    def result(self, updates: dict[str, int], **ray_fields: Any) -> RunResult:
        return RunResult(
            episodes=self.log.episodes,
            env_steps=self.env_steps,
            updates=dict(updates),
            win_rates=self.log.rates(),
            stopped_reason=self.stopped_reason,
            wall_s=time.perf_counter() - self.t0,
            history=list(self.log.history),
            events=list(self.events),
            **ray_fields,
        )

    def finish(self, result: RunResult) -> None:
        """The end-of-run files: the reward and win-rate figures, ``summary.json``, and the
        TensorBoard files closed."""
        if self.out_dir is None:
            return
        if self.board is not None:
            self.board.point(self.log, self.last_metrics)  # a run stopped between points
            self.board.close()
        if self.log.history:
            run_figures(self.out_dir, title=self.run.name)
        summary = asdict(result)
        summary.pop("history")
        (self.out_dir / run_folder.SUMMARY).write_text(json.dumps(summary, indent=2))


def check_resumable(payload: dict[str, Any], run: RunConfig) -> None:
    """Refuse a checkpoint of another run; only ``RESUMABLE`` fields may differ.

    The saved configuration is read through today's model first, so a checkpoint written
    before a field was added (with its default) is the same run, not another one.
    """
    saved = json.loads(payload["run_config"])
    try:
        saved = RunConfig.model_validate(saved).model_dump(mode="json")
    except ValueError:
        pass  # compared as written: the fields that differ are named below
    mine = run.model_dump(mode="json")
    diff = sorted(k for k in mine if k not in RESUMABLE and saved.get(k) != mine[k])
    if diff:
        raise ValueError(f"checkpoint is for another run configuration (differs in {diff})")


def write_config(out_dir: Path, run: RunConfig) -> Path:
    """The fully resolved run configuration, ``config.json`` in the run folder."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / run_folder.CONFIG
    path.write_text(json.dumps(run.model_dump(mode="json"), indent=2))
    return path
