"""MADDPG (paper section 3.2, eq. 6-7) for one team, every agent in one batched pass.

Each agent i has a deterministic tanh actor ``a_i = mu_i(o_i)`` and a centralized critic
``Q_i(x, a_team)`` whose context x is set by ``critic_input``.  Critic target (eq. 7):
``y_i = r_i + gamma (1 - done_i) Q'_i(x', mu'(o'))`` with the target actors choosing the
whole team's next actions.  Actor (eq. 6): ascend ``Q_i`` at the team's taken actions with
agent i's own replaced by ``mu_i(o_i)``.  Exploration adds Gaussian noise whose std decays
linearly from ``noise_std_start`` to ``noise_std_end`` over ``noise_decay_steps``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from agents.batch import TeamBatch, critic_input
from agents.config import MADDPGConfig
from agents.losses import maddpg_actor_loss, maddpg_critic_loss, td_errors, td_target
from agents.networks import TanhActor
from agents.offpolicy import OffPolicyLearner


class MADDPG(OffPolicyLearner):
    config: MADDPGConfig

    def _build(self) -> None:
        spec = self.spec
        self.actor = self._mlp(spec.obs_dim, spec.action_dim)
        self.critic = self._mlp(spec.critic_dim(self.config.critic_input), 1)
        self.actor_target = self._target(self.actor)
        self.critic_target = self._target(self.critic)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=self.config.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=self.config.critic_lr)

    def modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "critic": self.critic,
            "actor_target": self.actor_target,
            "critic_target": self.critic_target,
        }

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt}

    def greedy_module(self) -> nn.Module:
        return TanhActor(self.actor, self.spec.action_dim, gaussian=False)

    def noise_std(self) -> float:
        c = self.config
        frac = min(1.0, self.env_steps / c.noise_decay_steps)
        return c.noise_std_start + frac * (c.noise_std_end - c.noise_std_start)

    def _act(self, obs: Tensor, explore: bool, rng: np.random.Generator) -> Tensor:
        a = torch.tanh(self.actor(obs))
        if explore:
            noise = rng.standard_normal(a.shape).astype(np.float32) * self.noise_std()
            a = (a + torch.as_tensor(noise, device=a.device)).clamp(-1.0, 1.0)
        return a

    def _update(self, b: TeamBatch) -> dict[str, float]:
        c = self.config
        with torch.no_grad():
            next_a = self._critic_actions(torch.tanh(self.actor_target(b.next_obs)))
            next_a = next_a.transpose(0, 1)  # (B, n, 3)
            next_q = self.critic_target(critic_input(b.next_context, next_a)).squeeze(-1)
            y = td_target(b.reward, b.done, next_q, c.gamma)
        q = self.critic(critic_input(b.context, b.actions)).squeeze(-1)
        critic_loss, metrics = maddpg_critic_loss(q, y, b.mask, b.weights)
        self.last_td_errors = td_errors(q, y, b.mask).cpu().numpy()
        metrics["critic_grad_norm"] = self._step(
            critic_loss, self.critic_opt, self.critic, "critic"
        )

        pre = self.actor(b.obs)  # (n, B, 3) before the tanh
        mu = torch.tanh(pre)
        with self._frozen(self.critic):
            q_pi = self._policy_q(self.critic, b, mu)
        actor_loss, actor_metrics = maddpg_actor_loss(q_pi, b.mask, pre, c.action_reg)
        imitation, imitation_metrics = self._imitation(b, mu, q_pi, [self.critic])
        if imitation is not None:
            actor_loss = actor_loss + imitation
        metrics.update(actor_metrics, **imitation_metrics)
        metrics["actor_grad_norm"] = self._step(actor_loss, self.actor_opt, self.actor, "actor")
        metrics["noise_std"] = self.noise_std()
        return metrics

    def _update_targets(self) -> None:
        self._soft_update(self.actor_target, self.actor, self.config.tau)
        self._soft_update(self.critic_target, self.critic, self.config.tau)

    def _extra_state(self) -> dict[str, Any]:
        return {}
