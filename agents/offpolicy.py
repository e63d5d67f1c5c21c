"""What MADDPG and MASAC share: networks per team, replay batches, targets, the teacher.

An off-policy learner (``learns_from = "replay"``) runs ``update(sample)`` on a joint batch
drawn from the replay: each team slices its own agents and builds its critics' inputs
(``agents.batch``), updates its critics and actors, and moves its target networks every
``target_update_interval`` updates.  With ``LearnerConfig.teacher`` the actor loss also
imitates a scripted rung's actions on the learner's own states.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator, Sequence
from typing import ClassVar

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
from agents.learner import DataPath, TeamLearner
from agents.losses import imitation_loss
from agents.networks import SharedMLP, StackedMLP, forward_split, make_mlp, polyak_update


class OffPolicyLearner(TeamLearner):
    """Base of MADDPG and MASAC: subclasses build actors and critics and implement the losses."""

    config: LearnerConfig
    learns_from: ClassVar[DataPath] = "replay"
    structural: ClassVar[tuple[str, ...]] = ("hidden", "critic_input", "share_parameters")

    def __init__(
        self,
        config: LearnerConfig,
        spec: TeamSpec,
        *,
        seed: int = 0,
        device: torch.device | str | None = None,
    ) -> None:
        self.last_td_errors: np.ndarray | None = None  # (B,) of the last update, for priorities
        super().__init__(config, spec, seed=seed, device=device)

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

    def _critic_actions(self, actions: Tensor) -> Tensor:
        """An actor's actions as its critics see them (``jammer_switch``: the switch)."""
        return switch_jammer(actions) if self.config.jammer_switch else actions

    def teacher_weight(self) -> float:
        """The imitation term's weight now: ``teacher_weight``, decayed by environment steps."""
        return self.config.teacher_weight_at(self.env_steps)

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
        # Transitions played after a worker saw the decay end carry no labels (NaN,
        # ``BattleRunner.teacher_actions``): they are left out, not imitated.
        labelled = ~torch.isnan(b.teacher).any(dim=-1)
        labels = torch.nan_to_num(b.teacher, nan=0.0)
        mask = b.mask * labelled.to(b.mask.dtype)
        keep = None
        if self.config.teacher_filter:
            with torch.no_grad():
                mixed = (actions if acted is None else acted).detach().clone()
                mixed[..., cols] = labels[..., cols].to(mixed.dtype)  # bfloat16 updates
                q_teacher = torch.stack([self._policy_q(m, b, mixed) for m in critics])
                keep = (q_teacher.amin(dim=0) > q_pi.detach()).to(actions.dtype)
        loss, metrics = imitation_loss(actions[..., cols], labels[..., cols], mask, keep)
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
