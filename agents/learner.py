"""What MADDPG and MASAC share: networks per team, optimiser steps, targets, weights, state.

A learner owns one team.  Its whole interface to the rest of the system is
``act(obs, explore, rng)``, ``update(sample) -> metrics``, ``get_weights()`` /
``set_weights()`` (the actors, for rollout workers) and ``state_dict()`` /
``load_state_dict()`` (everything, for checkpoints).
"""

from __future__ import annotations

import contextlib
import copy
import math
import warnings
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from agents.batch import (
    ACTIONS,
    TeamBatch,
    TeamSpec,
    critic_input,
    switch_jammer,
    team_batch,
    with_own_actions,
)
from agents.config import LearnerConfig
from agents.losses import imitation_loss
from agents.networks import SharedMLP, StackedMLP, forward_split, make_mlp, polyak_update


class TrainingDiverged(RuntimeError):
    """A loss or gradient became NaN or infinite; the update was not applied."""


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def native_bfloat16(device: torch.device) -> bool:
    """Whether ``device`` runs bfloat16 matmuls natively (a GPU, or a CPU with AMX/AVX512-BF16).

    Elsewhere torch converts and falls back, and a bfloat16 update is several times slower
    than a float32 one (``benchmarks/RESULTS.md``).
    """
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    cpu = torch.cpu
    checks = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")  # private; may move
    return any(bool(getattr(cpu, name, lambda: False)()) for name in checks)


def clip_grad_per_agent(module: nn.Module, max_norm: float) -> Tensor:
    """Clip each agent's gradient norm separately; returns the norms before clipping (n,).

    A stacked module's parameters all lead with the agent axis, so agent i's gradient is the
    i-th slice of each; a shared module is one network and is clipped as a whole.
    """
    if isinstance(module, nn.ModuleList):  # e.g. MASAC's twin critics: each on its own
        return torch.stack([clip_grad_per_agent(m, max_norm) for m in module]).amax(dim=0)
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    if isinstance(module, StackedMLP):
        sq = sum(g.pow(2).flatten(1).sum(dim=1) for g in grads)
        norms = torch.as_tensor(sq).sqrt()
        if max_norm > 0:
            scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
            for g in grads:
                g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))
        return norms
    norm = torch.nn.utils.clip_grad_norm_(
        module.parameters(), max_norm if max_norm > 0 else math.inf
    )
    return norm.reshape(1)


class TeamLearner:
    """Base class: subclasses build ``self.actor`` and critics and implement the losses."""

    config: LearnerConfig
    actor: nn.Module

    def __init__(
        self,
        config: LearnerConfig,
        spec: TeamSpec,
        *,
        seed: int = 0,
        device: torch.device | str | None = None,
    ) -> None:
        self.config = config
        self.spec = spec
        self.device = torch.device(device) if device is not None else default_device()
        self.updates = 0  # gradient updates done
        self.last_td_errors: np.ndarray | None = None  # (B,) of the last update, for priorities
        self.env_steps = 0  # environment steps the trainer reported (for schedules)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self._build()
        self.precision_note: str | None = None  # why the chosen precision may be a poor fit
        if config.precision == "bfloat16" and not native_bfloat16(self.device):
            self.precision_note = (
                f"precision='bfloat16' on {self.device.type} without native bfloat16 "
                "(no AMX or AVX512-BF16): updates run several times slower than float32"
            )
            warnings.warn(self.precision_note, RuntimeWarning, stacklevel=2)

    # -- construction -----------------------------------------------------------------
    def _mlp(self, in_dim: int, out_dim: int) -> StackedMLP | SharedMLP:
        return make_mlp(
            self.spec.n_agents,
            in_dim,
            out_dim,
            self.config.hidden,
            shared=self.config.share_parameters,
            device=self.device,
        )

    def _build(self) -> None:
        raise NotImplementedError

    @staticmethod
    def _target(module: nn.Module) -> nn.Module:
        target = copy.deepcopy(module)
        target.requires_grad_(False)
        return target

    # -- acting -----------------------------------------------------------------------
    def act(self, obs: np.ndarray, explore: bool, rng: np.random.Generator) -> np.ndarray:
        """Actions (B, n, 3) in [-1, 1] for the team's observations (B, n, O)."""
        x = torch.as_tensor(
            np.ascontiguousarray(obs.swapaxes(0, 1)), dtype=torch.float32, device=self.device
        )
        with torch.no_grad():
            out = self._act(x, explore, rng)
        return out.transpose(0, 1).cpu().numpy()

    def _act(self, obs: Tensor, explore: bool, rng: np.random.Generator) -> Tensor:
        raise NotImplementedError

    def observe_env_steps(self, steps: int) -> None:
        self.env_steps += int(steps)

    # -- learning ---------------------------------------------------------------------
    def update(self, sample: dict[str, np.ndarray]) -> dict[str, float]:
        """One gradient update of every agent's critic(s) and actor from a joint sample."""
        c = self.config
        batch = team_batch(sample, self.spec, c.critic_input, self.device, c.jammer_switch)
        with self._autocast():
            metrics = self._update(batch)
        self.updates += 1
        if self.updates % self.config.target_update_interval == 0:
            self._update_targets()
        return metrics

    def _update(self, batch: TeamBatch) -> dict[str, float]:
        raise NotImplementedError

    def _update_targets(self) -> None:
        raise NotImplementedError

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        """The update's forward passes: bfloat16 matmuls under autocast, or plain float32."""
        enabled = self.config.precision == "bfloat16"
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=enabled)

    def _backward(self, loss: Tensor) -> None:
        """Backward outside autocast (as torch advises): each op runs in its forward's dtype."""
        with torch.autocast(self.device.type, enabled=False):
            loss.backward()

    def _step(
        self, loss: Tensor, optimizer: torch.optim.Optimizer, module: nn.Module, what: str
    ) -> float:
        """Backward, per-agent clip, NaN guard, optimiser step; returns the mean grad norm."""
        if not torch.isfinite(loss):
            raise TrainingDiverged(f"{what} loss is {loss.item()} at update {self.updates}")
        optimizer.zero_grad(set_to_none=True)
        self._backward(loss)
        norms = clip_grad_per_agent(module, self.config.grad_clip)
        if not torch.isfinite(norms).all():
            raise TrainingDiverged(f"{what} gradient is not finite at update {self.updates}")
        optimizer.step()
        return float(norms.mean())

    def _critic_actions(self, actions: Tensor) -> Tensor:
        """An actor's actions as its critics see them (``jammer_switch``: the switch)."""
        return switch_jammer(actions) if self.config.jammer_switch else actions

    def teacher_weight(self) -> float:
        """The imitation term's weight now: ``teacher_weight``, decayed by environment steps."""
        c = self.config
        if c.teacher is None:
            return 0.0
        if c.teacher_decay_steps == 0:
            return c.teacher_weight
        return c.teacher_weight * max(0.0, 1.0 - self.env_steps / c.teacher_decay_steps)

    def _imitation(
        self,
        b: TeamBatch,
        actions: Tensor,
        q_pi: Tensor,
        critics: Sequence[StackedMLP | SharedMLP],
        acted: Tensor | None = None,
    ) -> tuple[Tensor | None, dict[str, float]]:
        """The teacher term of the actor loss for the actors' ``actions`` (n, B, 3) on the
        ``teacher_dims`` columns; None without a teacher or once its weight has decayed to 0.

        With ``teacher_filter`` a sample is imitated only where the critics (the smaller of
        them, as in the actor loss) value the actor's action with the teacher's columns
        put in above the action ``acted`` itself (default ``actions``), whose value is
        ``q_pi`` (n, B).
        """
        teacher, weight = self.config.teacher, self.teacher_weight()
        if teacher is None:
            return None, {}
        if b.teacher is None:
            raise ValueError(
                f"this learner has teacher={teacher!r} but its sample holds no teacher actions "
                "(a replay built without teacher=True)"
            )
        if weight == 0.0:
            return None, {"teacher_weight": 0.0}
        cols = [ACTIONS.index(d) for d in self.config.teacher_dims]
        keep = None
        if self.config.teacher_filter:
            with torch.no_grad():
                mixed = (actions if acted is None else acted).detach().clone()
                mixed[..., cols] = b.teacher[..., cols].to(mixed.dtype)  # bfloat16 updates
                q_teacher = torch.stack([self._policy_q(m, b, mixed) for m in critics])
                keep = (q_teacher.amin(dim=0) > q_pi.detach()).to(actions.dtype)
        loss, metrics = imitation_loss(actions[..., cols], b.teacher[..., cols], b.mask, keep)
        metrics["teacher_weight"] = weight
        return weight * loss, metrics

    def _policy_q(self, critic: StackedMLP | SharedMLP, b: TeamBatch, actions: Tensor) -> Tensor:
        """Each agent's critic (n, B) at the team's taken actions with its own replaced by
        ``actions`` (n, B, 3) from its actor (paper eq. 6), for the actor update."""
        own = with_own_actions(b.actions, self._critic_actions(actions))  # (n, B, n, 3)
        if self.config.split_critic_input:
            return forward_split(critic, b.context, own.flatten(2)).squeeze(-1)
        return critic(critic_input(b.context, own)).squeeze(-1)

    @staticmethod
    @contextlib.contextmanager
    def _frozen(*modules: nn.Module) -> Iterator[None]:
        """No parameter gradients for ``modules`` (the critics during the actor update)."""
        for m in modules:
            m.requires_grad_(False)
        try:
            yield
        finally:
            for m in modules:
                m.requires_grad_(True)

    @staticmethod
    def _soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
        polyak_update(target, online, tau)

    # -- weights and checkpoints --------------------------------------------------------
    def get_weights(self) -> dict[str, np.ndarray]:
        """The actors' weights as numpy arrays: all a rollout worker needs to act."""
        return {k: v.detach().cpu().numpy() for k, v in self.actor.state_dict().items()}

    def set_weights(self, weights: dict[str, np.ndarray]) -> None:
        self.actor.load_state_dict({k: torch.as_tensor(v) for k, v in weights.items()})

    def modules(self) -> dict[str, nn.Module]:
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        return {
            "algorithm": self.config.algorithm,  # type: ignore[attr-defined]
            "config": self.config.model_dump(mode="json"),
            "spec": self.spec.__dict__,
            "modules": {k: m.state_dict() for k, m in self.modules().items()},
            "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()},
            "extra": self._extra_state(),
            "updates": self.updates,
            "env_steps": self.env_steps,
            "generator": self.generator.get_state(),
        }

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a checkpoint; refuses one made for another algorithm or scenario size."""
        mine = self.config.algorithm  # type: ignore[attr-defined]
        if state.get("algorithm") != mine:
            raise ValueError(
                f"checkpoint is for algorithm {state.get('algorithm')!r}, this learner is {mine!r}"
            )
        saved_spec: Any = state.get("spec")
        try:  # fields added since (slot_order) read with their default
            saved_spec = type(self.spec)(**saved_spec).__dict__
        except TypeError:
            pass  # not a spec of this kind: compared as written, and refused below
        if saved_spec != self.spec.__dict__:
            raise ValueError(
                f"checkpoint was made for team {state.get('spec')}, "
                f"this learner is for {self.spec.__dict__}"
            )
        saved = state.get("config", {})
        for key in ("hidden", "critic_input", "share_parameters"):
            if key in saved and saved[key] != self.config.model_dump(mode="json")[key]:
                raise ValueError(
                    f"checkpoint has {key}={saved[key]!r}, this learner has "
                    f"{self.config.model_dump(mode='json')[key]!r}"
                )
        for k, m in self.modules().items():
            m.load_state_dict(state["modules"][k])
        for k, o in self.optimizers().items():
            o.load_state_dict(state["optimizers"][k])
        self._load_extra_state(state.get("extra", {}))
        self.updates = int(state["updates"])
        self.env_steps = int(state["env_steps"])
        self.generator.set_state(state["generator"])
