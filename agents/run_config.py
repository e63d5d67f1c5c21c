"""A training run's whole configuration: the scenario, each team's controller, the budget.

One team, one controller: red and blue each choose MADDPG, MASAC (off-policy, from the
replay), MAPPO, IPPO (on-policy, from fresh trajectory segments), a scripted rung of the
simulator's ladder, or a frozen checkpoint.  MASAC red against MADDPG blue is the paper's
comparison and a normal configuration; so is MAPPO red against MADDPG blue.  The same model
is the request body of the HTTP API, so its JSON schema is the trainer's schema.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Discriminator, Field, Tag, model_validator

from agents.config import (
    PAPER_TABLE_1,
    MADDPGConfig,
    MASACConfig,
    ReplayConfig,
)
from agents.ppo_config import IPPOConfig, MAPPOConfig
from envs.config import ScenarioConfig, mixed_5v5
from envs.validation import FrozenModel, KindModel


class MADDPGTeam(KindModel):
    kind: Literal["maddpg"] = "maddpg"
    config: MADDPGConfig = Field(default_factory=MADDPGConfig, description="Hyperparameters")


class MASACTeam(KindModel):
    kind: Literal["masac"] = "masac"
    config: MASACConfig = Field(default_factory=MASACConfig, description="Hyperparameters")


class MAPPOTeam(KindModel):
    kind: Literal["mappo"] = "mappo"
    config: MAPPOConfig = Field(default_factory=MAPPOConfig, description="Hyperparameters")


class IPPOTeam(KindModel):
    kind: Literal["ippo"] = "ippo"
    config: IPPOConfig = Field(default_factory=IPPOConfig, description="Hyperparameters")


class ScriptedTeam(KindModel):
    kind: Literal["scripted"] = "scripted"
    name: Literal["random", "greedy", "tactical"] = Field(
        "greedy", description="Rung of the scripted ladder"
    )
    strength: float = Field(1.0, ge=0.0, le=1.0, description="Share of steps played by the rung")
    strength_start: float | None = Field(
        None,
        ge=0.0,
        le=1.0,
        description=(
            "A curriculum: the strength at the run's start, moving linearly to 'strength' "
            "over ramp_steps environment steps (None: 'strength' throughout)"
        ),
    )
    ramp_steps: int = Field(
        0, ge=0, le=1_000_000_000, description="Environment steps of the strength ramp"
    )

    @model_validator(mode="after")
    def _check_ramp(self) -> ScriptedTeam:
        if self.strength_start is not None and self.ramp_steps < 1:
            raise ValueError("ramp_steps must be at least 1 when strength_start is set")
        return self

    def strength_at(self, env_steps: int) -> float:
        """The rung's strength after ``env_steps`` environment steps of the run."""
        if self.strength_start is None:
            return self.strength
        frac = min(1.0, max(0, env_steps) / self.ramp_steps)
        return self.strength_start + frac * (self.strength - self.strength_start)


class FrozenTeam(KindModel):
    kind: Literal["frozen"] = "frozen"
    checkpoint: str = Field(..., min_length=1, description="Path of a checkpoint file")
    team: Literal["red", "blue"] = Field(
        "red", description="Which team of the checkpoint plays (its actors only)"
    )


Rung = Literal["random", "greedy", "tactical"]
RUNGS: tuple[Rung, ...] = ("random", "greedy", "tactical")


class LeagueMember(FrozenModel):
    """A frozen checkpoint of another run, as a member of a league's pool."""

    checkpoint: str = Field(..., min_length=1, description="Path of a checkpoint file")
    team: Literal["red", "blue"] = Field("red", description="Which team of the checkpoint plays")


class LeagueTeam(KindModel):
    """An opponent pool (``agents.league``, ``docs/league.md``): each battle's opponent is
    drawn from scripted anchors, frozen snapshots of the learning team taken during the run
    (playing through the east-west mirror), frozen checkpoints of other runs, and the
    learning team itself ("latest")."""

    kind: Literal["league"] = "league"
    anchors: list[Rung] = Field(
        default_factory=lambda: list(RUNGS),
        max_length=3,
        description="Scripted rungs always in the pool (never evicted)",
    )
    frozen: list[LeagueMember] = Field(
        default_factory=list, max_length=64, description="Checkpoints of other runs in the pool"
    )
    sampler: Literal["uniform", "latest", "pfsp"] = Field(
        "pfsp",
        description=(
            "How the past members are drawn: evenly, the newest snapshot, or prioritized "
            "fictitious self-play by the live win rate against each"
        ),
    )
    pfsp_weighting: Literal["hard", "linear", "variance", "even"] = Field(
        "hard",
        description=(
            "PFSP weight of a member against which the learning team scores p: (1-p)^2 "
            "(hard), 1-p (linear), p(1-p) (variance) or 1 (even)"
        ),
    )
    latest_share: float = Field(
        0.2, ge=0.0, le=1.0, description="Share of battles against the learning team itself"
    )
    anchor_share: float = Field(
        0.3, ge=0.0, le=1.0, description="Share of battles against the scripted anchors"
    )
    snapshot_every: int = Field(
        5_000,
        ge=0,
        le=100_000_000,
        description="Episodes between snapshots of the learning team offered to the pool (0: none)",
    )
    max_members: int = Field(
        16,
        ge=1,
        le=64,
        description="Largest pool (anchors, frozen and snapshots); the eviction rule keeps it",
    )
    gate: Literal["none", "beats_previous"] = Field(
        "none",
        description=(
            "Snapshot admission: always, or only a snapshot that beats the previous one and "
            "loses no ground against the anchors"
        ),
    )
    gate_battles: int = Field(
        200, ge=2, le=100_000, description="Battles per side of each admission match"
    )
    gate_tolerance: float = Field(
        0.05,
        ge=0.0,
        le=1.0,
        description="Score against an anchor a snapshot may drop below the previous one's",
    )
    window: int = Field(
        200, ge=1, le=100_000, description="Recent battles per member in its live win rate"
    )

    @model_validator(mode="after")
    def _check_pool(self) -> LeagueTeam:
        if self.latest_share + self.anchor_share > 1.0 + 1e-9:
            raise ValueError(
                f"latest_share + anchor_share must be at most 1, got {self.latest_share} + "
                f"{self.anchor_share} = {self.latest_share + self.anchor_share}"
            )
        if len(set(self.anchors)) != len(self.anchors):
            raise ValueError(f"anchors must not repeat a rung, got {self.anchors}")
        if not (self.anchors or self.frozen or self.snapshot_every or self.latest_share):
            raise ValueError(
                "the pool is empty: give anchors, frozen members, snapshot_every > 0 or "
                "latest_share > 0"
            )
        fixed = len(self.anchors) + len(self.frozen)
        room = 1 if self.snapshot_every else 0
        if fixed + room > self.max_members:
            raise ValueError(
                f"max_members must be at least {fixed + room} (anchors {len(self.anchors)} + "
                f"frozen {len(self.frozen)}{' + one snapshot' if room else ''}), "
                f"got {self.max_members}"
            )
        if self.anchor_share > 0 and not self.anchors:
            raise ValueError(f"anchor_share is {self.anchor_share} but anchors is empty")
        return self


def _kind(value: Any) -> str | None:
    return value.get("kind") if isinstance(value, dict) else getattr(value, "kind", None)


# A callable discriminator: the field-level range messages of FrozenModel wrap every field,
# which pydantic's inferred discriminators do not allow on the tag field.
TeamConfig = Annotated[
    Annotated[MADDPGTeam, Tag("maddpg")]
    | Annotated[MASACTeam, Tag("masac")]
    | Annotated[MAPPOTeam, Tag("mappo")]
    | Annotated[IPPOTeam, Tag("ippo")]
    | Annotated[ScriptedTeam, Tag("scripted")]
    | Annotated[FrozenTeam, Tag("frozen")]
    | Annotated[LeagueTeam, Tag("league")],
    Discriminator(
        _kind,
        custom_error_type="team_kind",
        custom_error_message=(
            "kind must be one of 'maddpg', 'masac', 'mappo', 'ippo', 'scripted', 'frozen', 'league'"
        ),
    ),
]
REPLAY_KINDS = ("maddpg", "masac")  # off-policy: learn from the joint replay
SEGMENT_KINDS = ("mappo", "ippo")  # on-policy: learn from fresh trajectory segments
LEARNING_KINDS = REPLAY_KINDS + SEGMENT_KINDS
LearningTeam = MADDPGTeam | MASACTeam | MAPPOTeam | IPPOTeam
OffPolicyTeam = MADDPGTeam | MASACTeam
OnPolicyTeam = MAPPOTeam | IPPOTeam


class DistributedConfig(FrozenModel):
    """How a run is spread over Ray actors (ignored by the single-process trainer).

    Each rollout worker steps ``RunConfig.n_battles`` battles and sends one chunk of
    ``n_battles * steps_per_call`` joint transitions per call.  See ``docs/distributed.md``.
    """

    workers: int = Field(2, ge=1, le=1024, description="Rollout workers at the start of the run")
    worker_cpus: float = Field(
        0.5, ge=0.01, le=64.0, description="Ray CPUs reserved by each rollout worker"
    )
    learner_cpus: float = Field(
        0.5, ge=0.0, le=64.0, description="Ray CPUs reserved by each learner actor"
    )
    learner_gpus: float | None = Field(
        None,
        ge=0.0,
        le=8.0,
        description="GPUs per learner actor; None: a share of one GPU when the cluster has GPUs",
    )
    steps_per_call: int = Field(
        25, ge=1, le=100_000, description="Environment steps a worker runs per call (chunk length)"
    )
    replay_shards: int = Field(1, ge=1, le=64, description="Replay actors the buffer is split over")
    prefetch: int = Field(
        2, ge=1, le=64, description="Sample requests each learner keeps in flight per shard"
    )
    updates_per_call: int = Field(
        10, ge=1, le=100_000, description="Gradient updates per learner call (one weight version)"
    )
    spi_error_buffer: float | None = Field(
        None,
        ge=1.0,
        le=1e12,
        description=(
            "Samples a learner may run ahead of or behind its samples-per-insert ratio; None: "
            "two learning rounds (2 x batch_size x updates_per_round)"
        ),
    )


class RunConfig(FrozenModel):
    """Everything a training run needs; written, fully resolved, into the run's folder."""

    name: str = Field("run", min_length=1, max_length=100, description="Run name")
    scenario: ScenarioConfig = Field(default_factory=ScenarioConfig, description="The battle")
    red: TeamConfig = Field(default_factory=MADDPGTeam, description="Red team's controller")
    blue: TeamConfig = Field(default_factory=MADDPGTeam, description="Blue team's controller")
    episodes: int = Field(6000, ge=1, le=100_000_000, description="Episodes to train")
    n_battles: int = Field(
        16, ge=1, le=65_536, description="Battles stepped at once by each rollout loop"
    )
    replay: ReplayConfig = Field(default_factory=ReplayConfig, description="Replay storage")
    seed: int = Field(0, ge=0, le=2**32 - 1, description="Seed of every random stream")
    checkpoint_every: int = Field(
        500, ge=0, le=100_000_000, description="Episodes between checkpoints (0: only at the end)"
    )
    checkpoint_replay: bool = Field(
        False, description="Save the replay contents with checkpoints (exact resume)"
    )
    keep_checkpoints: int = Field(
        0,
        ge=0,
        le=1_000_000,
        description="Keep only the newest this many checkpoints of the run (0: keep all)",
    )
    keep_checkpoint_every: int = Field(
        0,
        ge=0,
        le=100_000_000,
        description=(
            "With keep_checkpoints, also keep the first checkpoint at or after each multiple "
            "of this many episodes (training stages for cross-play; 0: none)"
        ),
    )
    metrics_window: int = Field(
        100, ge=1, le=100_000, description="Episodes in the moving win-rate window"
    )
    distributed: DistributedConfig = Field(
        default_factory=DistributedConfig, description="Ray workers, replay shards, learners"
    )

    def team(
        self, name: str
    ) -> MADDPGTeam | MASACTeam | MAPPOTeam | IPPOTeam | ScriptedTeam | FrozenTeam | LeagueTeam:
        return self.red if name == "red" else self.blue

    @property
    def league(self) -> LeagueTeam | None:
        """Blue's opponent pool, when blue is one."""
        return self.blue if isinstance(self.blue, LeagueTeam) else None

    @model_validator(mode="after")
    def _check_league(self) -> RunConfig:
        if isinstance(self.red, LeagueTeam):
            raise ValueError("red.kind must not be 'league': a league is blue's opponent pool")
        if self.league is not None:
            if self.red.kind not in LEARNING_KINDS:
                raise ValueError(
                    f"blue is a league, so red must learn (one of {list(LEARNING_KINDS)}), "
                    f"got red.kind={self.red.kind!r}"
                )
            if self.scenario.n_red != self.scenario.n_blue:
                raise ValueError(
                    "a league needs equal teams (its snapshots of red play blue), got "
                    f"n_red={self.scenario.n_red}, n_blue={self.scenario.n_blue}"
                )
            red_types, blue_types = (self.scenario.team_types(t) for t in ("red", "blue"))
            if red_types != blue_types:
                raise ValueError(
                    "a league needs the same UAV types on both sides, in the same order (its "
                    f"snapshots of red fly blue's UAVs): scenario.red_team gives {red_types}, "
                    f"scenario.blue_team {blue_types}"
                )
        return self

    @property
    def teacher_actions(self) -> bool:
        """Whether a learning team has a teacher rung, so the replay keeps its actions."""
        return any(
            isinstance(t, MADDPGTeam | MASACTeam) and t.config.teacher is not None
            for t in (self.red, self.blue)
        )

    def teams_learning_from(self, path: str) -> list[str]:
        """The teams whose learners learn from ``"replay"`` or from ``"segments"``."""
        kinds = REPLAY_KINDS if path == "replay" else SEGMENT_KINDS
        return [t for t in ("red", "blue") if self.team(t).kind in kinds]

    @property
    def segment_steps(self) -> int | None:
        """The on-policy teams' segment length (one value: checked), None without them."""
        steps = {self.team(t).config.segment_steps for t in self.teams_learning_from("segments")}  # type: ignore[union-attr]
        return steps.pop() if steps else None

    @property
    def call_steps(self) -> int:
        """Environment steps a Ray rollout worker runs per call: one on-policy segment when a
        team learns on-policy, else ``distributed.steps_per_call``."""
        steps = self.segment_steps
        return self.distributed.steps_per_call if steps is None else steps

    @model_validator(mode="after")
    def _check_segments(self) -> RunConfig:
        on = self.teams_learning_from("segments")
        lengths = {t: self.team(t).config.segment_steps for t in on}  # type: ignore[union-attr]
        if len(set(lengths.values())) > 1:
            raise ValueError(
                "red.config.segment_steps and blue.config.segment_steps must be equal (a "
                f"rollout call is one segment of both teams), got {lengths['red']} and "
                f"{lengths['blue']}"
            )
        for team, steps in lengths.items():
            # Every battle ends within max_steps, so one segment finishes at least this many
            # episodes: more than the budget, and the run would end before its first update.
            least = self.n_battles * (steps // self.scenario.max_steps)
            if least > self.episodes:
                raise ValueError(
                    f"{team}.config.segment_steps={steps} does not fit the episode budget: "
                    f"with n_battles={self.n_battles} and max_steps="
                    f"{self.scenario.max_steps} one segment finishes at least {least} "
                    f"episodes, more than episodes={self.episodes}; segment_steps must be at "
                    f"most {self._max_segment_steps()}"
                )
        return self

    def _max_segment_steps(self) -> int:
        """The longest segment whose battles cannot finish more than the episode budget."""
        return (self.episodes // self.n_battles + 1) * self.scenario.max_steps - 1


def _paper(red: TeamConfig, blue: TeamConfig, name: str) -> RunConfig:
    return RunConfig(
        name=name,
        red=red,
        blue=blue,
        episodes=6000,
        n_battles=16,
        checkpoint_every=500,
    )


# The on-policy recipe of docs/agents.md ("On-policy learners"): MAPPO with a centralized value
# on the global state, 2x64 ReLU networks, 256 battles per segment of 32 steps (8192
# battle-steps per update, two epochs of four minibatches), the heading autopilot and
# nearest-first observation slots.
MAPPO_RECIPE = {
    "actor_lr": 5e-4,
    "critic_lr": 5e-4,
    "entropy_coef": 0.01,
    "hidden": (64, 64),
    "activation": "relu",
    "epochs": 2,
    "minibatches": 4,
    "segment_steps": 32,
    "value_clip": 0.0,
}
MAPPO_SCENARIO = {"action_mode": "heading", "slot_order": "nearest"}
# The set encoder over the observation slots (agents/slots.py): it learns more per step than
# the MLP but costs about three times its update, so no preset flies it; its three seeds
# against greedy are in docs/agents.md ("mappo-vs-greedy with the set encoder").
MAPPO_SLOTS = {"network": "slots", "slot_width": 32}
# The budget in episodes, as for every run (about 98 steps each once the team fights), and the
# environment steps the learning rates anneal over.  One rollout worker and one learner on a
# 2-core machine train 150k episodes in 15-25 minutes with the MLP (benchmarks/RESULTS.md,
# docs/agents.md); against tactical the held-out win rate still rises at 150k.
MAPPO_BUDGET = (150_000, 15_000_000)
# mappo-vs-greedy and mappo-vs-tactical anneal their learning rates to zero, not a tenth
# (annealing to a tenth left one seed of three short of the tactical bar, and the MLP's seeds
# against greedy at 60k episodes short of the greedy bar), and cap the Gaussians' std at 1:
# the actions are clipped to [-1, 1], and uncapped the entropy bonus widened the turn and
# thrust stds to 1.75-3.1 by the end of the runs measured (docs/agents.md, "mappo-vs-tactical
# with the noise capped" and "mappo-vs-greedy: the MLP with the noise capped").
CAPPED_RECIPE = {"lr_final_fraction": 0.0, "max_log_std": 0.0}
# league-mappo also imitates the tactical rung for its first 6M steps, the weight falling from
# 1 to 0 (docs/league.md, "The taught league"): against tactical its seed 0 won 53.6% of
# 2000 held-out battles, where the same league untaught won 36.5%.
TAUGHT_RECIPE = {**CAPPED_RECIPE, "teacher": "tactical", "teacher_decay_steps": 6_000_000}


def _mappo(blue: TeamConfig, name: str, fields: dict[str, Any] | None = None) -> RunConfig:
    episodes, anneal = MAPPO_BUDGET
    recipe = {"lr_final_fraction": 0.1, **MAPPO_RECIPE, **(fields or {})}
    config = MAPPOConfig(**recipe, lr_anneal_steps=anneal)
    return RunConfig(
        name=name,
        scenario=ScenarioConfig(**MAPPO_SCENARIO),
        red=MAPPOTeam(config=config),
        blue=blue,
        episodes=episodes,
        n_battles=256,
        checkpoint_every=5_000,
        # A checkpoint holds the run's whole episode history: keep the newest three and the
        # first past every 10k episodes (the stages time-to-strength curves read).
        keep_checkpoints=3,
        keep_checkpoint_every=10_000,
        distributed=DistributedConfig(workers=1, worker_cpus=1.0, learner_cpus=1.0),
    )


def _mappo_selfplay() -> RunConfig:
    run = _mappo(ScriptedTeam(name="greedy"), "mappo-selfplay")
    # Two learners and a worker: half a CPU each learner, so that it fits two cores.
    return run.model_copy(
        update={
            "blue": run.red,
            "distributed": DistributedConfig(workers=1, worker_cpus=1.0, learner_cpus=0.5),
        }
    )


def _league_mappo() -> RunConfig:
    run = _mappo(ScriptedTeam(name="greedy"), "league-mappo", TAUGHT_RECIPE)
    # Half the battles against the scripted ladder (PFSP leans on the rung red beats least),
    # a fifth against red itself, the rest against its past snapshots.
    league = LeagueTeam(
        anchors=list(RUNGS),
        sampler="pfsp",
        pfsp_weighting="hard",
        latest_share=0.2,
        anchor_share=0.5,
        snapshot_every=10_000,
        max_members=16,
    )
    return run.model_copy(update={"blue": league})


def _mixed_5v5() -> RunConfig:
    # issue 19's heterogeneous swarm: 3 fighters, an electronic-warfare aircraft and a scout
    # a side (envs.config.MIXED_TYPES), MAPPO against the tactical rung flying the same mix.
    run = _mappo(ScriptedTeam(name="tactical"), "mixed-5v5")
    return run.model_copy(update={"scenario": mixed_5v5(**MAPPO_SCENARIO)})


PRESETS = {
    "mappo-vs-greedy": lambda: _mappo(
        ScriptedTeam(name="greedy"), "mappo-vs-greedy", CAPPED_RECIPE
    ),
    "mappo-vs-tactical": lambda: _mappo(
        ScriptedTeam(name="tactical"), "mappo-vs-tactical", CAPPED_RECIPE
    ),
    "mappo-selfplay": _mappo_selfplay,
    "league-mappo": _league_mappo,
    "mixed-5v5": _mixed_5v5,
    "paper-maddpg": lambda: _paper(
        MADDPGTeam(config=MADDPGConfig(**PAPER_TABLE_1)),
        MADDPGTeam(config=MADDPGConfig(**PAPER_TABLE_1)),
        "paper-maddpg",
    ),
    "paper-masac": lambda: _paper(
        MASACTeam(config=MASACConfig(**PAPER_TABLE_1)),
        MASACTeam(config=MASACConfig(**PAPER_TABLE_1)),
        "paper-masac",
    ),
    "masac-vs-maddpg": lambda: _paper(
        MASACTeam(config=MASACConfig(**PAPER_TABLE_1)),
        MADDPGTeam(config=MADDPGConfig(**PAPER_TABLE_1)),
        "masac-vs-maddpg",
    ),
}


def preset(name: str) -> RunConfig:
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name]()
