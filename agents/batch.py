"""One team's view of a sampled joint batch, as torch tensors, and its critics' inputs.

The replay keeps both teams' data of a step together, shaped (B, A, ...).  A learner slices
its own team (agents ``team`` of A) and the opponents, moves them to its device, and builds
the critic input its ``critic_input`` mode asks for:

  team                   own observations + own actions
  team_obs_opponent_obs  + the opponents' observations
  all                    + the opponents' actions (the original MADDPG); the target uses the
                         actions the opponents actually took at the next step (``next_actions``
                         in the replay), so no learner needs another team's networks
  state                  the global state + own actions
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from agents.config import CriticInput


@dataclass(frozen=True)
class TeamSpec:
    """Which agents of the joint arrays a learner controls, and the sizes it needs."""

    team: str  # "red" or "blue"
    first: int  # index of the team's first agent in the joint arrays
    n_agents: int
    n_opponents: int
    obs_dim: int
    state_dim: int
    action_dim: int = 3
    slot_order: str = "index"  # ScenarioConfig.slot_order: what the observation slots mean
    action_mode: str = "roll_rate"  # ScenarioConfig.action_mode: what the turn action means
    obs_k: int | None = None  # ScenarioConfig.obs_k: the nearest k UAVs have slots
    type_names: tuple[str, ...] = ("default",)  # ScenarioConfig.type_names: the type columns
    uav_types: tuple[str, ...] = ()  # the type of each of the team's UAVs (empty: all default)

    def __post_init__(self) -> None:  # a spec read back from JSON holds lists
        object.__setattr__(self, "type_names", tuple(self.type_names))
        object.__setattr__(self, "uav_types", tuple(self.uav_types))

    @property
    def own(self) -> slice:
        return slice(self.first, self.first + self.n_agents)

    @property
    def opponents(self) -> np.ndarray:
        total = self.n_agents + self.n_opponents
        idx = np.arange(total)
        return idx[(idx < self.first) | (idx >= self.first + self.n_agents)]

    def critic_dim(self, mode: CriticInput) -> int:
        own_act = self.n_agents * self.action_dim
        if mode == "state":
            return self.state_dim + own_act
        dim = self.n_agents * self.obs_dim + own_act
        if mode in ("team_obs_opponent_obs", "all"):
            dim += self.n_opponents * self.obs_dim
        if mode == "all":
            dim += self.n_opponents * self.action_dim
        return dim


ACTIONS = ("turn", "thrust", "jammer")  # the action's columns (LearnerConfig.teacher_dims)
JAMMER = ACTIONS.index("jammer")  # the column the simulator reads as a switch: on where > 0


def switch_jammer(actions: Tensor) -> Tensor:
    """Actions (..., 3) with the jammer as the switch the simulator applies: +1 on, -1 off.

    The forward value is the switch; the gradient is the identity's (straight through), so
    an actor learns from its critic's difference between on and off however far its output
    sits from the threshold, where the raw action's gradient would be flat on either side.
    """
    raw = actions[..., JAMMER : JAMMER + 1]
    hard = torch.where(raw > 0, 1.0, -1.0).to(raw.dtype)
    switch = raw + (hard - raw).detach()
    return torch.cat([actions[..., :JAMMER], switch, actions[..., JAMMER + 1 :]], dim=-1)


def _switched(actions: np.ndarray) -> np.ndarray:
    """Replay actions with the jammer column as the switch the simulator applied."""
    out = actions.copy()
    out[..., JAMMER] = np.where(actions[..., JAMMER] > 0, 1.0, -1.0)
    return out


@dataclass(frozen=True)
class TeamBatch:
    obs: Tensor  # (n, B, O) own team, agent-major
    next_obs: Tensor  # (n, B, O)
    actions: Tensor  # (B, n, 3) own team's actions as taken
    reward: Tensor  # (n, B)
    done: Tensor  # (n, B) 1.0 where the agent's episode ended with this step
    mask: Tensor  # (n, B) 1.0 where the agent was alive and acted
    context: Tensor  # (B, D_ctx) the critic input apart from own actions
    next_context: Tensor  # (B, D_ctx)
    weights: Tensor | None  # (B,) importance weights (prioritized replay) or None
    teacher: Tensor | None = None  # (n, B, 3) the teacher rung's actions, when it has one


def _flat(x: np.ndarray) -> np.ndarray:
    return x.reshape(x.shape[0], -1)


def team_batch(
    sample: dict[str, np.ndarray],
    spec: TeamSpec,
    mode: CriticInput,
    device: torch.device,
    jammer_switch: bool = False,
) -> TeamBatch:
    """Slice a joint sample (B, A, ...) for ``spec``'s team and build its critic context;
    with ``jammer_switch`` every taken action's jammer is the switch it set (+1/-1)."""
    own, opp = spec.own, spec.opponents

    def t(x: np.ndarray) -> Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float32, device=device)

    def context(obs: np.ndarray, opp_actions: np.ndarray, state: np.ndarray) -> np.ndarray:
        if mode == "state":
            return state
        parts = [_flat(obs[:, own])]
        if mode in ("team_obs_opponent_obs", "all"):
            parts.append(_flat(obs[:, opp]))
        if mode == "all":
            parts.append(_flat(opp_actions))
        return np.concatenate(parts, axis=1)

    obs, next_obs = sample["obs"], sample["next_obs"]
    weights, teacher = sample.get("weights"), sample.get("teacher")
    # A down UAV's action is ignored by the simulator and may be anything (even NaN): zero it,
    # since it is part of its team-mates' critic inputs.
    active = sample["active"][..., None]
    taken, next_taken = sample["actions"], sample["next_actions"]
    if jammer_switch:
        taken, next_taken = _switched(taken), _switched(next_taken)
    actions = np.where(active, taken, 0.0)
    next_actions = np.where(active & ~sample["done"][..., None], next_taken, 0.0)
    return TeamBatch(
        obs=t(obs[:, own].swapaxes(0, 1)),
        next_obs=t(next_obs[:, own].swapaxes(0, 1)),
        actions=t(actions[:, own]),
        reward=t(sample["rewards"][:, own].T),
        done=t(sample["done"][:, own].T),
        mask=t(sample["active"][:, own].T),
        context=t(context(obs, actions[:, opp], sample["state"])),
        next_context=t(context(next_obs, next_actions[:, opp], sample["next_state"])),
        weights=None if weights is None else t(weights),
        teacher=None if teacher is None else t(teacher[:, own].swapaxes(0, 1)),
    )


def critic_input(context: Tensor, joint_actions: Tensor) -> Tensor:
    """Critic input from the shared context and the team's joint actions.

    ``joint_actions`` (B, n, 3) gives one input (B, D) shared by every agent's critic;
    (n, B, n, 3) gives each agent its own (n, B, D), as the actor update needs.
    """
    if joint_actions.dim() == 3:
        return torch.cat([context, joint_actions.flatten(1)], dim=-1)
    n = joint_actions.shape[0]
    return torch.cat([context.expand(n, *context.shape), joint_actions.flatten(2)], dim=-1)


def with_own_actions(taken: Tensor, policy: Tensor) -> Tensor:
    """(n, B, n, 3): for agent i the team's taken actions with i's replaced by its policy's.

    ``taken`` is (B, n, 3) from the replay, ``policy`` (n, B, 3) from the actors; the
    gradient of agent i's critic flows into agent i's action only (paper eq. 6).
    """
    n = policy.shape[0]
    eye = torch.eye(n, dtype=torch.bool, device=policy.device)[:, None, :, None]
    return torch.where(eye, policy.transpose(0, 1)[None], taken[None])
