"""Typed, frozen hyperparameters of the on-policy learners MAPPO and IPPO.

Both are PPO (Schulman et al. 2017) for a team of UAVs, with what users of MAPPO (Yu et al.
2022) expect: GAE, the clipped surrogate, value and observation normalisation, advantage
normalisation, learning-rate annealing, an entropy bonus, gradient clipping, minibatches
and epochs.  They differ only in what the value function sees:

  mappo  a centralized value: the global state with the UAV's own observation
         (``value_input="state"``, MAPPO's agent-specific global state) or the whole
         team's observations (``"team_obs"``), plus the agent id with shared parameters
  ippo   each UAV's value from its own observation only

Names mean one thing each:
  * ``segment_steps`` is the length T of the fixed-length trajectory segments an update
    consumes: every battle of a rollout loop contributes T consecutive steps, so one update
    learns from ``n_battles * segment_steps`` battle-steps (per rollout worker on Ray);
  * ``epochs`` passes over that segment, each split into ``minibatches`` gradient steps;
  * ``clip_ratio`` bounds the probability ratio pi_new / pi_behaviour in the surrogate;
  * ``team_reward`` is the share of each UAV's reward replaced by its team's mean reward
    (OpenAI Five's "team spirit"): 0 keeps the simulator's per-UAV rewards, 1 gives every
    UAV of the team the same reward.
The defaults are the recipe measured in ``docs/agents.md`` ("On-policy learners: MAPPO and
IPPO"): 2x64 ReLU networks (MAPPO's reference width) and two epochs of four minibatches,
which on a 2-core CPU trained stronger teams per minute than 2x128 tanh networks with four
epochs, because they consume 3.5 times the data in the same time.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from agents.config import TeacherOptions

ValueInput = Literal["state", "team_obs", "own_obs"]
Activation = Literal["tanh", "relu"]


class PPOConfig(TeacherOptions):
    """What MAPPO and IPPO share (a teacher rung too: ``TeacherOptions``)."""

    actor_lr: float = Field(5e-4, gt=0.0, le=1.0, description="Actor Adam learning rate")
    critic_lr: float = Field(5e-4, gt=0.0, le=1.0, description="Value function Adam learning rate")
    lr_anneal_steps: int = Field(
        0,
        ge=0,
        le=10_000_000_000,
        description=(
            "Environment steps over which both learning rates fall linearly to "
            "lr_final_fraction of their start (0: constant learning rates)"
        ),
    )
    lr_final_fraction: float = Field(
        0.1, ge=0.0, le=1.0, description="Learning rates at the end of the annealing, as a share"
    )
    gamma: float = Field(0.99, ge=0.0, le=1.0, description="Discount factor")
    gae_lambda: float = Field(0.95, ge=0.0, le=1.0, description="GAE lambda")
    clip_ratio: float = Field(
        0.2, gt=0.0, le=10.0, description="PPO clip: the ratio is kept within 1 +/- this"
    )
    value_clip: float = Field(
        0.0,
        ge=0.0,
        le=100.0,
        description=(
            "Clip of the value update around the behaviour value, in normalised value units "
            "(0: no value clipping)"
        ),
    )
    entropy_coef: float = Field(
        0.01, ge=0.0, le=10.0, description="Weight of the entropy bonus in the actor loss"
    )
    epochs: int = Field(2, ge=1, le=100, description="Passes over each segment")
    minibatches: int = Field(4, ge=1, le=1024, description="Gradient steps per pass")
    grad_clip: float = Field(
        0.5, ge=0.0, le=1e6, description="Max gradient norm of each network (0 disables)"
    )
    hidden: tuple[int, ...] = Field(
        (64, 64), min_length=1, max_length=8, description="Hidden layer widths"
    )
    activation: Activation = Field("relu", description="Hidden activation: 'relu' or 'tanh'")
    share_parameters: bool = Field(
        True, description="One actor and one value network for the team, with an agent-id input"
    )
    segment_steps: int = Field(
        32, ge=1, le=100_000, description="Steps per battle in each trajectory segment"
    )
    obs_norm: bool = Field(
        True,
        description=(
            "Normalise observations by running mean and variance (kept in checkpoints and "
            "sent to workers with the weights)"
        ),
    )
    value_norm: bool = Field(
        True, description="Regress the value on returns normalised by their running statistics"
    )
    adv_norm: bool = Field(True, description="Normalise advantages within each minibatch")
    team_reward: float = Field(
        1.0,
        ge=0.0,
        le=1.0,
        description=(
            "Share of each UAV's reward replaced by its team's mean reward over the UAVs that "
            "acted (0: per-UAV rewards, 1: one team reward)"
        ),
    )
    network: Literal["mlp", "slots"] = Field(
        "mlp",
        description=(
            "The networks' input: 'mlp' on the flat observation (its first layer grows with the "
            "teams), or 'slots', a set encoder pooling each kind of observation slot, whose "
            "size does not depend on the team sizes (agents.slots)"
        ),
    )
    slot_width: int = Field(
        64, ge=1, le=4096, description="Width of each slot's embedding with network='slots'"
    )
    init_log_std: float = Field(
        -0.5, ge=-5.0, le=2.0, description="Initial log std of the turn and thrust Gaussians"
    )
    max_log_std: float | None = Field(
        None,
        ge=-5.0,
        le=2.0,
        description=(
            "Cap on the log std of the turn and thrust Gaussians, kept by projecting the "
            "parameter after each actor step (None: no cap). The actions are clipped to "
            "[-1, 1], so past a std of about 1 a wider Gaussian costs the return almost "
            "nothing and the entropy bonus alone widens it"
        ),
    )
    precision: Literal["float32", "bfloat16"] = Field(
        "float32",
        description=(
            "Matmul precision of the update: 'bfloat16' runs the networks' forward passes "
            "under torch autocast (weights, optimiser state, the distribution, the losses and "
            "acting stay float32). Fast on GPUs and on CPUs with AMX or AVX512-BF16"
        ),
    )
    max_policy_lag: int = Field(
        4,
        ge=0,
        le=1_000,
        description=(
            "Ray pipeline: a segment collected with weights more than this many versions "
            "behind the learner's is dropped; fresher ones are used with the ratio taken "
            "against their behaviour log-probabilities"
        ),
    )

    @model_validator(mode="after")
    def _check_hidden(self) -> PPOConfig:
        bad = [h for h in self.hidden if not 1 <= h <= 8192]
        if bad:
            raise ValueError(f"hidden widths must be between 1 and 8192, got {list(self.hidden)}")
        return self

    @model_validator(mode="after")
    def _check_log_std(self) -> PPOConfig:
        cap = self.max_log_std
        if cap is not None and self.init_log_std > cap:
            raise ValueError(
                f"init_log_std ({self.init_log_std:g}) must be at most max_log_std ({cap:g})"
            )
        return self


class MAPPOConfig(PPOConfig):
    """MAPPO: a shared actor with an agent id and a centralized value function."""

    algorithm: Literal["mappo"] = "mappo"
    value_input: Literal["state", "team_obs"] = Field(
        "state",
        description=(
            "What the value sees: 'state' (the global state with the UAV's own observation) "
            "or 'team_obs' (the observations of the whole team)"
        ),
    )


class IPPOConfig(PPOConfig):
    """IPPO: independent PPO, each UAV's value from its own observation."""

    algorithm: Literal["ippo"] = "ippo"

    @property
    def value_input(self) -> ValueInput:
        return "own_obs"


OnPolicyConfig = MAPPOConfig | IPPOConfig
