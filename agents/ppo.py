"""MAPPO and IPPO: PPO for one team, a shared actor and a shared value network.

Every UAV of the team runs the same actor on its own observation with its agent id
(``SharedMLP``), normalised by running statistics (``agents.normalize``).  The actor's head
gives the action distribution of ``agents.distributions`` (Gaussian turn and thrust with a
learned std, a Bernoulli jammer).  The value network sees, per ``value_input``:

  state     the global state (``envs.core.global_states``) and the UAV's own observation:
            MAPPO's agent-specific global state
  team_obs  the observations of the whole team (MAPPO with a centralized value on what the
            team knows)
  own_obs   the UAV's own observation (IPPO)

plus the agent id, and regresses on returns normalised by their running statistics.

One update (``learn``) consumes one or more fixed-length segments (``agents.segments``) once:
team rewards, GAE on the behaviour policy's own value estimates, the value statistics
updated with the returns, then ``epochs`` passes of ``minibatches`` gradient steps of the
clipped surrogate with an entropy bonus (actor) and the clipped value loss (value), each
network with its own Adam and gradient clip, and last the observation statistics updated
with the segment's inputs (so the update itself runs with the statistics the data was
collected with, and the ratio starts at exactly 1 on fresh data).  Only the UAVs that acted
are in a batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, cast

import numpy as np
import torch
from torch import Tensor, nn

from agents import distributions as dist
from agents.batch import ACTIONS, TeamSpec
from agents.learner import DataPath, TeamLearner
from agents.losses import (
    explained_variance,
    ppo_imitation_loss,
    ppo_policy_loss,
    ppo_value_loss,
)
from agents.networks import SharedMLP, from_modules, split_sequential
from agents.normalize import RunningNorm
from agents.ppo_config import IPPOConfig, MAPPOConfig, PPOConfig, ValueInput
from agents.segments import ActStep, Segment, gae, team_rewards
from agents.slots import ObsLayout, SlotNet, StateSlotNet, TeamSlotNet

POLICY_HEAD_SCALE = 0.01  # the initial policy is near uniform: means ~0, jammer p ~ 1/2


Body = SharedMLP | SlotNet | TeamSlotNet | StateSlotNet


class PolicyNet(nn.Module):
    """Observation statistics, the shared actor and the Gaussians' log-stds: (n, B, O) in,
    the distribution's head (n, B, 3) out (``agents.distributions``).  With
    ``network="slots"`` the body is a set encoder (``agents.slots``) that keeps its own
    statistics per slot kind, and nothing in the module depends on the team sizes."""

    def __init__(
        self, spec: TeamSpec, config: PPOConfig, device: torch.device | None = None
    ) -> None:
        super().__init__()
        self.norm: nn.Module
        self.body: Body
        self.obs_norm = config.obs_norm
        if config.network == "slots":
            self.norm = nn.Identity()
            self.body = SlotNet(
                ObsLayout.of(spec), 3, config.hidden, config.slot_width, config.activation, device
            )
            last = self.body.head[-1]
        else:
            self.norm = RunningNorm(spec.obs_dim, enabled=config.obs_norm, device=device)
            self.body = SharedMLP(
                spec.n_agents,
                spec.obs_dim,
                3,
                config.hidden,
                config.activation,
                device=device,
                dtype=torch.float32,
            )
            last = self.body.net[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.weight.mul_(POLICY_HEAD_SCALE)
            last.bias.zero_()
        self.log_std = nn.Parameter(
            torch.full((dist.CONTINUOUS,), config.init_log_std, device=device)
        )

    def forward(self, obs: Tensor) -> Tensor:
        return self.body(self.norm(obs))

    def forward_ids(self, obs: Tensor, ids: Tensor) -> Tensor:
        """Flat samples: observations (M, O) of agents ``ids`` (M,) -> heads (M, 3)."""
        return self.body.forward_ids(self.norm(obs), ids)

    def update_inputs(self, x: Tensor) -> None:
        """Merge the observations (..., O) into the input statistics."""
        _update_inputs(self, x)


def _update_inputs(net: PolicyNet | ValueNet, x: Tensor) -> None:
    if isinstance(net.body, SharedMLP):
        assert isinstance(net.norm, RunningNorm)
        net.norm.update(x)
    elif net.obs_norm:  # off, the slot statistics stay at mean 0, variance 1: the identity
        net.body.update(x)


class ValueNet(nn.Module):
    """Input statistics, the shared value network and the return statistics; ``forward``
    gives the normalised value (n, B), ``value`` the value in reward units."""

    def __init__(
        self,
        spec: TeamSpec,
        mode: ValueInput,
        config: PPOConfig,
        device: torch.device | None = None,
    ) -> None:
        super().__init__()
        in_dim = value_input_dim(mode, spec.n_agents, spec.obs_dim, spec.state_dim)
        self.norm: nn.Module
        self.body: Body
        self.obs_norm = config.obs_norm
        if config.network == "slots":
            layout, args = ObsLayout.of(spec), (config.slot_width, config.activation, device)
            self.norm = nn.Identity()
            if mode == "own_obs":
                self.body = SlotNet(layout, 1, config.hidden, *args)
            elif mode == "team_obs":
                self.body = TeamSlotNet(layout, 1, config.hidden, *args)
            else:
                self.body = StateSlotNet(layout, spec, 1, config.hidden, *args)
        else:
            self.norm = RunningNorm(in_dim, enabled=config.obs_norm, device=device)
            self.body = SharedMLP(
                spec.n_agents,
                in_dim,
                1,
                config.hidden,
                config.activation,
                device=device,
                dtype=torch.float32,
            )
        self.returns = RunningNorm(1, enabled=config.value_norm, clip=float("inf"), device=device)

    def forward(self, x: Tensor) -> Tensor:
        return self.body(self.norm(x)).squeeze(-1)

    def forward_ids(self, x: Tensor, ids: Tensor) -> Tensor:
        return self.body.forward_ids(self.norm(x), ids).squeeze(-1)

    def value(self, x: Tensor) -> Tensor:
        return self.returns.denormalize(self.forward(x).unsqueeze(-1)).squeeze(-1)

    def team_values(self, obs: Tensor, state: Tensor, mode: ValueInput) -> Tensor:
        """Values (n, B) in reward units of the team's observations (n, B, O) and the global
        state (B, S): ``value`` on ``value_inputs``, with the set encoder's state pooled once
        per battle rather than once per UAV."""
        if isinstance(self.body, StateSlotNet) and mode == "state":
            y = self.body.forward_split(obs, state)  # self.norm is the identity: see __init__
        else:
            y = self.forward(value_inputs(obs, state, mode)).unsqueeze(-1)
        return self.returns.denormalize(y).squeeze(-1)

    def update_inputs(self, x: Tensor) -> None:
        """Merge the value inputs (..., D) into the input statistics."""
        _update_inputs(self, x)


class GreedyPolicy(nn.Module):
    """The deterministic policy: the most likely action, as the simulator takes it."""

    def __init__(self, actor: PolicyNet) -> None:
        super().__init__()
        self.actor = actor

    def forward(self, obs: Tensor) -> Tensor:
        return dist.env_actions(dist.mode(self.actor(obs)))


class StackedGreedy(nn.Module):
    """K members' ``GreedyPolicy``s over ``SharedMLP`` bodies as one module: their input
    statistics stacked and their networks one ``StackedMLP`` over the member axis
    (``from_modules``, the one-hot id columns included: evaluated as a per-agent bias, as
    ``SharedMLP`` does).  ``forward(obs, members)`` takes observations
    (C, n, B, O) and which member plays each of the C slices (a member may play several,
    so that uneven shares need not be padded to the largest) and returns (C, n, B, 3): the
    same function as each member's ``GreedyPolicy`` (up to float rounding) at one batched
    matmul per layer.  Mapping the members' modules with ``torch.func.vmap`` cost several
    times a single call in per-operation overhead (``benchmarks/bench_league.py``)."""

    mean: Tensor  # (K, 1, O) float32, each member's input means
    scale: Tensor  # (K, 1, O) float32, 1 / sqrt(var + eps)

    def __init__(self, policies: Sequence[GreedyPolicy]) -> None:
        super().__init__()
        bodies = [cast(SharedMLP, p.actor.body) for p in policies]
        norms = [cast(RunningNorm, p.actor.norm) for p in policies]
        self.normalize, self.clip = norms[0].enabled, norms[0].clip
        self.register_buffer("mean", torch.stack([m.mean for m in norms]).float()[:, None])
        scale = torch.stack([torch.rsqrt(m.var + m.eps) for m in norms]).float()[:, None]
        self.register_buffer("scale", scale)  # (K, 1, O) each, as RunningNorm applies them
        self.mlp = from_modules([b.net for b in bodies])

    @torch.no_grad()
    def load(self, k: int, policy: GreedyPolicy) -> None:
        """Member k's weights and input statistics copied from ``policy`` (of this shape):
        a member that keeps learning (the league's ``latest``) is refreshed so."""
        norm = cast(RunningNorm, policy.actor.norm)
        linears, _ = split_sequential(cast(SharedMLP, policy.actor.body).net)
        for layer, lin in zip(self.mlp.linears, linears, strict=True):
            layer.weight[k].copy_(lin.weight.t())
            layer.bias[k, 0].copy_(lin.bias)
        self.mean[k, 0].copy_(norm.mean)
        self.scale[k, 0].copy_(torch.rsqrt(norm.var + norm.eps))

    @staticmethod
    def of(policies: Sequence[nn.Module]) -> StackedGreedy | None:
        """The stacked module, or None unless every policy is a ``GreedyPolicy`` over a
        ``SharedMLP`` of one shape with the same input normalisation."""

        def shape(p: nn.Module) -> tuple[Any, ...] | None:
            if not isinstance(p, GreedyPolicy) or not isinstance(p.actor.body, SharedMLP):
                return None
            b, norm = p.actor.body, cast(RunningNorm, p.actor.norm)
            return (b.n, b.in_dim, b.out_dim, b.hidden, b.activation, norm.enabled, norm.clip)

        shapes = {shape(p) for p in policies}
        if len(shapes) != 1 or None in shapes:
            return None
        return StackedGreedy(cast(Sequence[GreedyPolicy], policies))

    def forward(self, obs: Tensor, members: Tensor) -> Tensor:
        c, n, b, o = obs.shape
        x = obs.reshape(c, n * b, o)
        if self.normalize:
            mean, scale = self.mean.index_select(0, members), self.scale.index_select(0, members)
            x = ((x - mean) * scale).clamp(-self.clip, self.clip)
        first, *rest = self.mlp.linears
        w = first.weight.index_select(0, members)  # (C, O + n, H): the inputs', then the ids'
        per_agent = w[:, o:] + first.bias.index_select(0, members)  # (C, n, H): W onehot + b
        h = torch.bmm(x, w[:, :o]).view(c, n, b, -1) + per_agent[:, :, None]
        x = self.mlp.act(h.view(c, n * b, -1))  # agent-major rows: agent = row // b
        for i, layer in enumerate(rest):
            pick = layer.bias.index_select(0, members), layer.weight.index_select(0, members)
            x = torch.baddbmm(pick[0], x, pick[1])
            x = self.mlp.act(x) if i < len(rest) - 1 else x
        return dist.env_actions(dist.mode(x.view(c, n, b, -1)))


def value_inputs(obs: Tensor, state: Tensor, mode: ValueInput) -> Tensor:
    """The value network's input (n, B, D) from the team's observations (n, B, O), agent-major,
    and the global state (B, S)."""
    n = obs.shape[0]
    if mode == "own_obs":
        return obs
    if mode == "state":
        return torch.cat([state.unsqueeze(0).expand(n, -1, -1), obs], dim=-1)
    team = obs.transpose(0, 1).flatten(1)  # (B, n * O)
    return team.unsqueeze(0).expand(n, -1, -1)


def value_input_dim(mode: ValueInput, n: int, obs_dim: int, state_dim: int) -> int:
    return {"own_obs": obs_dim, "state": state_dim + obs_dim, "team_obs": n * obs_dim}[mode]


class PPOLearner(TeamLearner):
    """PPO for a team (MAPPO or IPPO by its config's value input)."""

    config: PPOConfig
    actor: PolicyNet
    critic: ValueNet
    learns_from: ClassVar[DataPath] = "segments"
    structural: ClassVar[tuple[str, ...]] = (
        "hidden",
        "activation",
        "obs_norm",
        "value_norm",
        "network",
        "slot_width",
    )

    @classmethod
    def any_size(cls, config: Any) -> bool:
        return bool(config.network == "slots")  # agents.slots: nothing sized by the teams

    @property
    def value_input(self) -> ValueInput:
        return self.config.value_input  # type: ignore[attr-defined, no-any-return]

    def _build(self) -> None:
        spec, c = self.spec, self.config
        self.actor = PolicyNet(spec, c, self.device)
        self.critic = ValueNet(spec, self.value_input, c, self.device)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, eps=1e-5)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=c.critic_lr, eps=1e-5)
        # The action columns the teacher term imitates, as a 0/1 mask over (turn, thrust, jammer).
        self._teacher_columns = torch.tensor(
            [float(a in c.teacher_dims) for a in ACTIONS], device=self.device
        )

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "critic": self.critic}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt}

    def acting_modules(self) -> dict[str, nn.Module]:
        # Workers estimate the values of the states they visit, so they need the critic too.
        return {"actor": self.actor, "critic": self.critic}

    def greedy_module(self) -> nn.Module:
        return GreedyPolicy(self.actor)

    def stacked_greedy(self, others: Sequence[TeamLearner]) -> nn.Module | None:
        return StackedGreedy.of([x.greedy_module() for x in others])

    # -- acting -------------------------------------------------------------------------
    def _act(self, obs: Tensor, explore: bool, rng: np.random.Generator) -> Tensor:
        head = self.actor(obs)
        raw = dist.sample(head, self.actor.log_std, rng)[0] if explore else dist.mode(head)
        return dist.env_actions(raw)

    def _tensor(self, x: np.ndarray) -> Tensor:
        return torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float32, device=self.device)

    def explore(self, obs: np.ndarray, state: np.ndarray, rng: np.random.Generator) -> ActStep:
        """The behaviour policy's step on the team's observations (B, n, O) and the global
        state (B, S): sampled actions with their log-probabilities and value estimates."""
        x = self._tensor(obs.swapaxes(0, 1))  # (n, B, O)
        with torch.no_grad():
            head = self.actor(x)
            raw, logp = dist.sample(head, self.actor.log_std, rng)
            v = self.critic.team_values(x, self._tensor(state), self.value_input)
        return ActStep(
            actions=dist.env_actions(raw).transpose(0, 1).cpu().numpy(),
            raw=raw.transpose(0, 1).cpu().numpy(),
            log_prob=logp.transpose(0, 1).cpu().numpy(),
            value=v.transpose(0, 1).cpu().numpy(),
        )

    def values(self, obs: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Value estimates (B, n) in reward units."""
        with torch.no_grad():
            x = self._tensor(obs.swapaxes(0, 1))
            v = self.critic.team_values(x, self._tensor(state), self.value_input)
            return v.transpose(0, 1).cpu().numpy()

    # -- learning -------------------------------------------------------------------------
    def learning_rates(self) -> tuple[float, float]:
        """The actor's and the value's learning rates now (annealed by environment steps)."""
        c = self.config
        scale = 1.0
        if c.lr_anneal_steps > 0:
            frac = min(1.0, self.env_steps / c.lr_anneal_steps)
            scale = 1.0 - frac * (1.0 - c.lr_final_fraction)
        return c.actor_lr * scale, c.critic_lr * scale

    def _samples(self, seg: Segment) -> dict[str, np.ndarray]:
        """A segment's advantages and returns, and its acting samples flattened (M, ...)."""
        c, n = self.config, self.spec.n_agents
        if seg.obs.shape[2:] != (n, self.spec.obs_dim):
            raise ValueError(
                f"segment of team {seg.team} holds observations {seg.obs.shape[2:]}, this "
                f"learner's team has {(n, self.spec.obs_dim)}"
            )
        reward = team_rewards(seg.reward, seg.active, c.team_reward)
        adv, ret = gae(
            reward, seg.value, seg.done, seg.active, seg.last_value, c.gamma, c.gae_lambda
        )
        sel = seg.active.reshape(-1)
        ids = np.broadcast_to(np.arange(n), seg.active.shape).reshape(-1)[sel]
        out = {
            "obs": seg.obs.reshape(-1, seg.obs.shape[-1])[sel],
            "ids": ids,
            "raw": seg.raw.reshape(-1, 3)[sel],
            "log_prob": seg.log_prob.reshape(-1)[sel],
            "value": seg.value.reshape(-1)[sel],
            "advantage": adv.reshape(-1)[sel],
            "return": ret.reshape(-1)[sel],
        }
        # The labels are needed while the weight is above 0.  A worker stops labelling once
        # the weight at its view of the run's steps is 0, and this learner's view is never
        # behind the view a segment was recorded with, so an unlabelled segment meets a
        # learner whose weight is 0 too.
        weight = c.teacher_weight_at(self.env_steps)
        if weight > 0.0:
            if seg.teacher is None:
                raise ValueError(
                    f"this learner has teacher={c.teacher!r} (weight {weight:.3g} at "
                    f"{self.env_steps} environment steps) but the segment of team {seg.team} "
                    "holds no teacher actions (recorded without the rung's labels)"
                )
            out["teacher"] = seg.teacher.reshape(-1, 3)[sel]
        if self.value_input == "state":
            state = np.broadcast_to(
                seg.state[:, :, None, :], (*seg.active.shape, seg.state.shape[-1])
            )
            out["value_in"] = np.concatenate(
                [state.reshape(-1, state.shape[-1])[sel], out["obs"]], axis=1
            )
        elif self.value_input == "team_obs":
            team = seg.obs.reshape(*seg.obs.shape[:2], 1, -1)
            team = np.broadcast_to(team, (*seg.active.shape, team.shape[-1]))
            out["value_in"] = team.reshape(-1, team.shape[-1])[sel]
        else:
            out["value_in"] = out["obs"]
        return out

    def learn(self, segments: Sequence[Segment]) -> dict[str, float]:
        """One PPO update on ``segments`` (each consumed once); returns its metrics."""
        if not segments:
            raise ValueError("learn needs at least one segment")
        parts = [self._samples(s) for s in segments]
        data = {k: self._tensor(np.concatenate([p[k] for p in parts])) for k in parts[0]}
        data["ids"] = data["ids"].long()
        c = self.config
        actor_lr, critic_lr = self.learning_rates()
        for group in self.actor_opt.param_groups:
            group["lr"] = actor_lr
        for group in self.critic_opt.param_groups:
            group["lr"] = critic_lr
        returns = self.critic.returns
        returns.update(data["return"].unsqueeze(-1))
        target = returns(data["return"].unsqueeze(-1)).squeeze(-1)
        old_value = returns(data["value"].unsqueeze(-1)).squeeze(-1)
        m = data["obs"].shape[0]
        size = max(1, m // c.minibatches)
        stats: dict[str, list[float]] = {}
        # The last epoch's values, each sample's as its minibatch saw it: the explained
        # variance, without another pass of the value over every sample.
        value_seen = torch.zeros_like(target)
        for _ in range(c.epochs):
            perm = torch.randperm(m, generator=self.generator, device=self.device)
            for k in range(c.minibatches):
                idx = perm[k * size : (k + 1) * size] if k < c.minibatches - 1 else perm[k * size :]
                if idx.numel() == 0:
                    continue
                step = self._minibatch_step(data, target, old_value, idx, value_seen)
                for key, value in step.items():
                    stats.setdefault(key, []).append(value)
        self.actor.update_inputs(data["obs"])
        self.critic.update_inputs(data["value_in"])
        self.updates += 1
        metrics = {k: float(np.mean(v)) for k, v in stats.items()}
        std = self.actor.log_std.detach().exp().cpu().numpy()
        metrics.update(
            actor_loss=metrics["policy_loss"],
            critic_loss=metrics["value_loss"],
            explained_variance=explained_variance(value_seen, target),
            actor_lr=actor_lr,
            turn_std=float(std[0]),
            thrust_std=float(std[1]),
            jammer_on=float(data["raw"][:, dist.CONTINUOUS].mean()),
            samples=float(m),
            segments=float(len(segments)),
        )
        return metrics

    def _minibatch_step(
        self,
        data: dict[str, Tensor],
        target: Tensor,
        old_value: Tensor,
        idx: Tensor,
        value_seen: Tensor,
    ) -> dict[str, float]:
        """One actor and one value step on the samples ``idx``; their values before the
        step are written into ``value_seen``."""
        c = self.config
        ids = data["ids"][idx]
        with self._autocast():  # the distribution and the losses stay float32
            head = self.actor.forward_ids(data["obs"][idx], ids).float()
        logp = dist.log_prob(head, self.actor.log_std, data["raw"][idx])
        adv = data["advantage"][idx]
        if c.adv_norm and adv.numel() > 1:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        policy_loss, metrics = ppo_policy_loss(logp, data["log_prob"][idx], adv, c.clip_ratio)
        entropy = dist.entropy(head, self.actor.log_std).mean()
        metrics["entropy"] = entropy.item()
        actor_loss = policy_loss - c.entropy_coef * entropy
        weight = c.teacher_weight_at(self.env_steps)
        if weight > 0.0:  # behaviour cloning of the teacher rung on the team's own states
            imitation, imitation_metrics = ppo_imitation_loss(
                head, data["teacher"][idx], self._teacher_columns
            )
            actor_loss = actor_loss + weight * imitation
            metrics.update(imitation_metrics)
        if c.teacher is not None:
            metrics["teacher_weight"] = weight
        metrics["actor_grad_norm"] = self._step(actor_loss, self.actor_opt, self.actor, "actor")
        if c.max_log_std is not None:  # projected: the cap holds and the std may still fall
            with torch.no_grad():
                self.actor.log_std.clamp_(max=c.max_log_std)
        with self._autocast():
            v = self.critic.forward_ids(data["value_in"][idx], ids).float()
        value_seen[idx] = v.detach()
        value_loss, value_metrics = ppo_value_loss(v, old_value[idx], target[idx], c.value_clip)
        metrics.update(value_metrics)
        metrics["critic_grad_norm"] = self._step(value_loss, self.critic_opt, self.critic, "value")
        return metrics

    def _extra_state(self) -> dict[str, Any]:
        return {}


class MAPPO(PPOLearner):
    config: MAPPOConfig
    structural: ClassVar[tuple[str, ...]] = (*PPOLearner.structural, "value_input")


class IPPO(PPOLearner):
    config: IPPOConfig
