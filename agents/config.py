"""Typed, frozen hyperparameters for the learners, with the paper's Table 1 as presets.

Names mean one thing each:
  * ``tau`` is the fraction a target network moves toward its online network at each target
    update: ``target <- (1 - tau) target + tau online``.  The paper's "soft update factor 0.99"
    is the share kept, so tau = 0.01.
  * ``update_every`` is the number of environment steps (battle-steps, summed over parallel
    battles) between learning rounds; each round runs ``updates_per_round`` gradient updates,
    and every ``target_update_interval`` gradient updates the targets move by ``tau``.
See ``docs/agents.md`` for how each entry of Table 1 is read.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from envs.validation import FrozenModel

CriticInput = Literal["team", "team_obs_opponent_obs", "all", "state"]
CRITIC_INPUTS: tuple[str, ...] = ("team", "team_obs_opponent_obs", "all", "state")
Precision = Literal["float32", "bfloat16"]
Teacher = Literal["greedy", "tactical"]
ActionName = Literal["turn", "thrust", "jammer"]  # the action's columns, in order


class TeacherOptions(FrozenModel):
    """A scripted rung whose actions on the learner's own states the actor also imitates,
    with a weight that may decay (every learner's option: ``docs/agents.md``)."""

    teacher: Teacher | None = Field(
        None,
        description=(
            "A scripted rung ('greedy' or 'tactical') that labels every state the team meets "
            "with the action it would take there; the actor loss adds teacher_weight times "
            "the distance to that action (behaviour cloning on the learner's own states: "
            "squared for MADDPG's and MASAC's actions and for MAPPO's and IPPO's Gaussian "
            "means, the jammer switch's cross-entropy for MAPPO and IPPO). None: pure "
            "reinforcement learning"
        ),
    )
    teacher_weight: float = Field(
        1.0, ge=0.0, le=1000.0, description="Weight of the imitation term in the actor loss"
    )
    teacher_dims: tuple[ActionName, ...] = Field(
        ("turn", "thrust", "jammer"),
        min_length=1,
        max_length=3,
        description=(
            "The action columns imitated; the others are left to reinforcement learning "
            "(e.g. ('turn', 'thrust') to fly like the teacher and learn the jammer)"
        ),
    )
    teacher_decay_steps: int = Field(
        0,
        ge=0,
        le=1_000_000_000,
        description=(
            "Environment steps over which teacher_weight falls linearly to 0 (0: it stays)"
        ),
    )

    @model_validator(mode="after")
    def _check_teacher_dims(self) -> TeacherOptions:
        if len(set(self.teacher_dims)) != len(self.teacher_dims):
            raise ValueError(
                f"teacher_dims must name each of turn, thrust, jammer at most once, "
                f"got {list(self.teacher_dims)}"
            )
        return self

    def teacher_weight_at(self, env_steps: int) -> float:
        """The imitation term's weight after ``env_steps`` environment steps (0 without a
        teacher): ``teacher_weight``, falling linearly over ``teacher_decay_steps``."""
        if self.teacher is None:
            return 0.0
        if self.teacher_decay_steps == 0:
            return self.teacher_weight
        return self.teacher_weight * max(0.0, 1.0 - env_steps / self.teacher_decay_steps)


class LearnerConfig(TeacherOptions):
    """What MADDPG and MASAC share: networks, optimisation, replay and update cadence."""

    actor_lr: float = Field(1e-3, gt=0.0, le=1.0, description="Actor Adam learning rate")
    critic_lr: float = Field(1e-3, gt=0.0, le=1.0, description="Critic Adam learning rate")
    gamma: float = Field(0.95, ge=0.0, le=1.0, description="Discount factor")
    tau: float = Field(
        0.01, gt=0.0, le=1.0, description="Fraction a target network moves toward the online one"
    )
    hidden: tuple[int, ...] = Field(
        (128, 128), min_length=1, max_length=8, description="Hidden layer widths"
    )
    batch_size: int = Field(512, ge=1, le=1_000_000, description="Transitions per gradient update")
    warmup_steps: int = Field(
        1_000, ge=0, le=100_000_000, description="Environment steps before the first update"
    )
    update_every: int = Field(
        100, ge=1, le=1_000_000, description="Environment steps between learning rounds"
    )
    updates_per_round: int = Field(
        1, ge=1, le=100_000, description="Gradient updates in each learning round"
    )
    target_update_interval: int = Field(
        1, ge=1, le=1_000_000, description="Gradient updates between soft target updates"
    )
    grad_clip: float = Field(
        0.5, ge=0.0, le=1e6, description="Max gradient norm per agent network (0 disables)"
    )
    critic_input: CriticInput = Field(
        "all",
        description=(
            "What each agent's critic sees: 'team' (own team's observations and actions), "
            "'team_obs_opponent_obs' (plus the opponents' observations), 'all' (plus the "
            "opponents' actions, as in the original MADDPG), or 'state' (the global state and "
            "the own team's actions)"
        ),
    )
    share_parameters: bool = Field(
        False, description="One actor and one critic for the whole team, with an agent-id input"
    )
    split_critic_input: bool = Field(
        False,
        description=(
            "In the actor update, run each critic's first layer as two matmuls so that no "
            "input gradient is formed for the context columns (only the actions need one): "
            "the same function with 11-16% fewer update flops in 5 vs 5, but other float "
            "rounding, hence another run, than the default concatenated input"
        ),
    )
    jammer_switch: bool = Field(
        False,
        description=(
            "Critics see the jammer as the switch the simulator applies (+1 on, -1 off, "
            "from the action's sign) and the actor's gradient passes straight through the "
            "switch; off: they see the raw action, whose value beyond the sign changes nothing"
        ),
    )
    teacher_filter: bool = Field(
        True,
        description=(
            "Imitate only where the critic values the teacher's action above the actor's "
            "(the Q-filter of Nair et al. 2018), so the actor may leave the teacher where "
            "its critic finds better; off: imitate everywhere"
        ),
    )
    precision: Precision = Field(
        "float32",
        description=(
            "Matmul precision of the gradient update: 'bfloat16' runs its forward passes under "
            "torch autocast (weights, optimiser state, losses and acting stay float32). Fast on "
            "GPUs and on CPUs with AMX or AVX512-BF16; several times slower on CPUs without"
        ),
    )

    @model_validator(mode="after")
    def _check_hidden(self) -> LearnerConfig:
        bad = [h for h in self.hidden if not 1 <= h <= 8192]
        if bad:
            raise ValueError(f"hidden widths must be between 1 and 8192, got {list(self.hidden)}")
        return self


class MADDPGConfig(LearnerConfig):
    """MADDPG (paper section 3.2): deterministic tanh actors with Gaussian exploration."""

    algorithm: Literal["maddpg"] = "maddpg"
    noise_std_start: float = Field(
        0.3, ge=0.0, le=2.0, description="Exploration noise std at the start of training"
    )
    noise_std_end: float = Field(
        0.05, ge=0.0, le=2.0, description="Exploration noise std after decay"
    )
    noise_decay_steps: int = Field(
        200_000, ge=1, le=1_000_000_000, description="Environment steps of linear noise decay"
    )
    action_reg: float = Field(
        1e-3,
        ge=0.0,
        le=10.0,
        description=(
            "Weight of the mean squared pre-tanh actor output in the actor loss (the MADDPG "
            "reference code's 1e-3): keeps actions off tanh's flat tails"
        ),
    )


class MASACConfig(LearnerConfig):
    """MASAC (paper section 3.3): squashed-Gaussian actors, twin critics, learned temperature."""

    algorithm: Literal["masac"] = "masac"
    alpha_lr: float = Field(3e-4, gt=0.0, le=1.0, description="Temperature Adam learning rate")
    init_alpha: float = Field(0.2, gt=0.0, le=100.0, description="Initial entropy temperature")
    target_entropy: float | None = Field(
        None,
        ge=-1000.0,
        le=1000.0,
        description="Entropy target per agent; None means -action_dim (SAC's usual choice)",
    )
    learn_alpha: bool = Field(True, description="Tune the temperature automatically")


AlgorithmConfig = MADDPGConfig | MASACConfig


class ReplayConfig(FrozenModel):
    """The replay storage both teams' learners sample from (joint transitions)."""

    capacity: int = Field(
        1_000_000, ge=1, le=100_000_000, description="Capacity in joint transitions (battle-steps)"
    )
    prioritized: bool = Field(
        False,
        description=(
            "Proportional prioritized sampling; a transition's priority is the mean |TD error| "
            "over active agents from the learner that sampled it last"
        ),
    )
    alpha: float = Field(0.6, ge=0.0, le=1.0, description="Priority exponent")
    beta: float = Field(0.4, ge=0.0, le=1.0, description="Importance-sampling exponent")


# The paper's Table 1 (its replay size, 1e6 "100w", is ReplayConfig's default capacity).
# "Soft update step 200" is read as in the MADDPG reference code the table mirrors: learn
# every 200 environment steps, one update, then a soft target update by tau.
PAPER_TABLE_1 = {
    "actor_lr": 0.01,
    "critic_lr": 0.001,
    "gamma": 0.95,
    "tau": 0.01,
    "hidden": (128, 128),
    "batch_size": 512,
    "update_every": 200,
    "updates_per_round": 1,
    "target_update_interval": 1,
    "warmup_steps": 512,
}


def paper_maddpg() -> MADDPGConfig:
    return MADDPGConfig(**PAPER_TABLE_1)


def paper_masac() -> MASACConfig:
    return MASACConfig(**PAPER_TABLE_1)
