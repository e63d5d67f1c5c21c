"""Policies the control plane plays with: a run's teams from a checkpoint, or a scripted rung.

Used by ``POST /evaluations`` (A against B, both side assignments, greedy actions) and by the
replays of ``GET /runs/{id}/replays/{n}`` (one battle flown by a run's teams as of the
checkpoint at episode ``n``).  Checkpoints are read with ``torch.load(weights_only=True)``
(``agents.checkpoint.load``): tensors and plain containers only, never a pickled object.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, Tag

from agents.run_config import FrozenTeam, RunConfig, ScriptedTeam
from agents.run_folder import NAME_PATTERN as CHECKPOINT_PATTERN
from envs.config import ScenarioConfig
from envs.validation import FrozenModel, KindModel

RUN_ID_PATTERN = r"^[a-z0-9]{1,32}$"


# A scripted rung as a policy is the same thing as a scripted team: one model for both.
ScriptedPolicySpec = ScriptedTeam


class CheckpointPolicySpec(KindModel):
    """A team of a run's checkpoint (the run's latest when no file is named)."""

    kind: Literal["checkpoint"] = "checkpoint"
    run_id: str = Field(..., pattern=RUN_ID_PATTERN, description="The run that saved it")
    checkpoint: str | None = Field(
        None,
        pattern=CHECKPOINT_PATTERN,
        description="Checkpoint file name (ckpt-NNNNNNNN.pt); None: the run's latest",
    )
    team: Literal["red", "blue"] = Field("red", description="Which of the run's teams plays")


def _policy_kind(value: Any) -> str | None:
    return value.get("kind") if isinstance(value, dict) else getattr(value, "kind", None)


PolicySpec = Annotated[
    Annotated[ScriptedPolicySpec, Tag("scripted")]
    | Annotated[CheckpointPolicySpec, Tag("checkpoint")],
    Discriminator(
        _policy_kind,
        custom_error_type="policy_kind",
        custom_error_message="kind must be one of 'scripted', 'checkpoint'",
    ),
]


class EvaluationCreate(FrozenModel):
    """Two policies, A and B, played against each other on both sides of the map."""

    policy_a: PolicySpec = Field(..., description="Policy A (counts are from A's point of view)")
    policy_b: PolicySpec = Field(..., description="Policy B")
    episodes: int = Field(100, ge=1, le=10_000, description="Battles per seed and side")
    seeds: list[Annotated[int, Field(ge=0, le=2**32 - 1)]] = Field(
        default_factory=lambda: [0], min_length=1, max_length=16, description="Evaluation seeds"
    )
    scenario: ScenarioConfig | None = Field(
        None,
        description="The battle; None: the checkpoints' run scenario (or the default scenario "
        "for two scripted policies)",
    )


def scripted_policy(spec: ScriptedPolicySpec) -> Any:
    """The scripted rung a spec names, as a batched policy."""
    from envs.scripted import make_policy

    return make_policy(spec.name, strength=spec.strength)


def checkpoint_policy(path: Path, team: str, scenario: ScenarioConfig) -> Any:
    """The ``team`` of the checkpoint at ``path`` as a greedy Policy for ``scenario``."""
    from agents.evaluate import LearnerPolicy
    from agents.teams import load_frozen, team_spec

    learner = load_frozen(
        FrozenTeam(checkpoint=str(path), team=team),  # type: ignore[arg-type]
        team_spec(scenario, team),
    )
    return LearnerPolicy(learner)


def run_team_policy(run: RunConfig, team: str, checkpoint: Path) -> Any:
    """What played ``team`` in ``run`` as of ``checkpoint``: its learner, rung or frozen team."""
    from agents.run_config import LEARNING_KINDS

    cfg = run.team(team)
    if cfg.kind in LEARNING_KINDS:
        return checkpoint_policy(checkpoint, team, run.scenario)
    if isinstance(cfg, ScriptedTeam):
        return scripted_policy(cfg)
    assert isinstance(cfg, FrozenTeam)
    return checkpoint_policy(Path(cfg.checkpoint), cfg.team, run.scenario)


def build_policy(
    spec: ScriptedPolicySpec | CheckpointPolicySpec, path: str | None, scenario: ScenarioConfig
) -> Any:
    """The Policy a spec names; ``path`` is a checkpoint spec's file, resolved by the server."""
    if isinstance(spec, ScriptedPolicySpec):
        return scripted_policy(spec)
    if path is None:
        raise ValueError(f"checkpoint policy of run {spec.run_id} has no resolved file")
    return checkpoint_policy(Path(path), spec.team, scenario)


def evaluate_policies(
    request_json: str, paths: dict[str, str | None], scenario_json: str
) -> dict[str, Any]:
    """Play A against B as the request says; ``paths`` holds each checkpoint policy's file.

    Runs as a Ray task (``services.control.manager``); returns A's wins, draws and losses with 95%
    Wilson intervals as red, as blue and in total.
    """
    from agents.evaluate import evaluate

    req = EvaluationCreate.model_validate_json(request_json)
    scenario = ScenarioConfig.model_validate_json(scenario_json)
    policies = [build_policy(getattr(req, k), paths[k], scenario) for k in ("policy_a", "policy_b")]
    result = evaluate(
        policies[0],
        policies[1],
        scenario,
        episodes=req.episodes,
        seeds=tuple(req.seeds),
        both_sides=scenario.n_red == scenario.n_blue,
    )
    return {"scenario": json.loads(scenario_json), **result.as_dict()}


def replay_json(rec: Any) -> dict[str, Any]:
    """A recorded battle as plain data for the dashboard's replay viewer."""
    cfg = rec.cfg
    return {
        "n_red": cfg.n_red,
        "n_blue": cfg.n_blue,
        "arena_size": cfg.arena_size,
        "dt": cfg.dt,
        "steps": rec.steps,
        "seed": rec.seed,
        "names": list(rec.names),
        "pos": [[[round(float(v), 1) for v in p] for p in frame] for frame in rec.pos],
        "heading": [[round(float(h), 3) for h in frame] for frame in rec.heading],
        "alive": [[bool(a) for a in frame] for frame in rec.alive],
        "shots": [[[s, t, bool(h)] for s, t, h in step] for step in rec.shots],
        "outcome": {"red": int(rec.outcome[0]), "blue": int(rec.outcome[1])},
        "summary": rec.summary(),
    }
