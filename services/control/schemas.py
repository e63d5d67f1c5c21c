"""What clients send to the control plane and what they get back.

``RunCreate`` embeds the very ``RunConfig`` the trainers use, so the OpenAPI schema of a run
is the trainer's schema (and its range errors are the trainer's).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from agents.run_config import PRESETS, RunConfig, preset
from envs.validation import FrozenModel
from services.jobs.crossplay import CrossplayCreate
from services.jobs.policies import EvaluationCreate

RunState = Literal["pending", "running", "succeeded", "failed", "stopped"]
EvalState = Literal["running", "succeeded", "failed"]
# The replay files a run's checkpoint can be flown into (services.control.run_files).
ReplayFormat = Literal["acmi", "gif", "json"]


class Problem(BaseModel):
    """What a refused request gets back (400, 401, 404, 409): a sentence saying why."""

    detail: str


def _one_of_config_and_preset(schema: dict[str, Any]) -> None:
    """RunCreate's schema as the server reads it: exactly one of ``config`` (a RunConfig) and
    ``preset`` (a known name) is present, and neither may be null."""
    props = schema["properties"]
    for name in ("config", "preset"):
        field = props[name]
        (given,) = [s for s in field.pop("anyOf") if s.get("type") != "null"]
        field.pop("default", None)
        field.update(given)
    props["preset"]["enum"] = sorted(PRESETS)
    schema["oneOf"] = [{"required": ["config"]}, {"required": ["preset"]}]


class RunCreate(FrozenModel):
    """A run to start: its whole ``config``, or the name of a ``preset`` (one of the two)."""

    model_config = ConfigDict(json_schema_extra=_one_of_config_and_preset)

    config: RunConfig | None = Field(
        None, description="The run: scenario, teams, budget, Ray layout"
    )
    preset: str | None = Field(
        None,
        description=f"A named run configuration instead of config: one of {sorted(PRESETS)}",
    )
    submission_id: str | None = Field(
        None,
        pattern=r"^[A-Za-z0-9._:-]{1,100}$",
        description="Client key: submitting the same key again returns the first run",
    )

    @field_validator("preset")
    @classmethod
    def _known_preset(cls, name: str | None) -> str | None:
        if name is not None and name not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
        return name

    @model_validator(mode="after")
    def _one_of(self) -> RunCreate:
        given = [name for name in ("config", "preset") if name in self.model_fields_set]
        if len(given) != 1 or getattr(self, given[0]) is None:
            raise ValueError("give exactly one of config (a RunConfig) and preset (a name)")
        return self

    def run_config(self) -> RunConfig:
        """The run to start: the config given, or the named preset's."""
        return self.config if self.config is not None else preset(str(self.preset))


class ScaleRequest(FrozenModel):
    """The body of ``POST /runs/{id}/scale``."""

    workers: int = Field(..., ge=1, le=1024, description="Rollout workers the run should have")


class Progress(BaseModel):
    """A run's progress as the API reports it: episodes, steps, workers, win rates."""

    episodes: int = 0
    target_episodes: int = 0
    fraction: float = 0.0
    env_steps: int = 0
    workers: int = 0
    target_workers: int = 0
    updates: dict[str, int] = Field(default_factory=dict)
    win_rates: dict[str, float] = Field(default_factory=dict)
    policy_lag: dict[str, float | None] = Field(default_factory=dict)


class RunPublic(BaseModel):
    """A run as the API returns it."""

    id: str
    name: str
    state: RunState
    reason: str | None = None
    detail: str | None = Field(
        None, description="The traceback of a run that failed with an exception"
    )
    submission_id: str | None = None
    owner: str | None = Field(
        None, description="The account that submitted it (None on a server without accounts)"
    )
    config: RunConfig
    progress: Progress
    latest: dict[str, Any] | None = Field(
        None, description="The latest episode record and throughput row"
    )
    created_at: float
    started_at: float | None = None
    ended_at: float | None = None
    links: dict[str, str]


class LeagueMemberPublic(BaseModel):
    """One member of a run's opponent pool with its sampling weight and results."""

    id: str = Field(..., description="latest, anchor:<rung>, frozen:<n> or snapshot:<episode>")
    kind: str
    joined_episode: int
    weight: float = Field(..., description="Share of the next battles against it (0-1)")
    games: int
    wins: int = Field(..., description="The learning (red) team's wins against it")
    draws: int
    losses: int
    recent_games: int = Field(..., description="Battles in its live window")
    score: float = Field(..., description="Red's live score against it: wins + draws/2")


class LeaguePublic(BaseModel):
    """A run's opponent pool: ``GET /runs/{id}/league``."""

    run_id: str
    episode: int = Field(..., description="The run's episode count when the pool was reported")
    sampler: str | None = None
    members: list[LeagueMemberPublic]
    departed: list[dict[str, Any]] = Field(
        default_factory=list, description="Members that left, with their results"
    )
    events: list[dict[str, Any]] = Field(
        default_factory=list, description="Joins, leaves and refused snapshots, in order"
    )


class RunsPublic(BaseModel):
    """One page of runs."""

    data: list[RunPublic]
    count: int = Field(..., description="Runs matching the filter in all pages")


class CheckpointPublic(BaseModel):
    """One checkpoint file of a run."""

    name: str
    episode: int
    bytes: int
    url: str


class CheckpointsPublic(BaseModel):
    """A run's checkpoints."""

    data: list[CheckpointPublic]
    count: int


class ReplaysPublic(BaseModel):
    """What a run's replays can be made of: checkpoint episodes and formats."""

    episodes: list[int] = Field(..., description="Checkpoint episodes a replay can be flown at")
    formats: list[ReplayFormat]


class EvaluationPublic(BaseModel):
    """An evaluation job as the API returns it."""

    id: str
    state: EvalState
    reason: str | None = None
    request: EvaluationCreate
    result: dict[str, Any] | None = None
    created_at: float
    ended_at: float | None = None


class EvaluationsPublic(BaseModel):
    """One page of evaluations."""

    data: list[EvaluationPublic]
    count: int


class CrossplayPublic(BaseModel):
    """A cross-play job as the API returns it."""

    id: str
    state: EvalState
    reason: str | None = None
    request: CrossplayCreate
    result: dict[str, Any] | None = Field(
        None,
        description="pairs_done, pairs_total; when done also table, ratings, equilibrium, "
        "populations",
    )
    created_at: float
    ended_at: float | None = None


class CrossplaysPublic(BaseModel):
    """One page of cross-play jobs."""

    data: list[CrossplayPublic]
    count: int


class Health(BaseModel):
    """``GET /healthz``: the service's state now."""

    status: Literal["ok", "degraded"]
    ray: bool
    database: str = Field(
        description="How runs are stored: wal (SQLite's journal mode) or postgresql"
    )
    polls: bool = Field(
        description="Whether this replica polls the runs' hosts (it holds the poll lease); "
        "a replica that does not answers reads from the shared database"
    )
    runs: dict[str, int]
