"""MASAC (paper section 3.3, eq. 8) for one team, every agent in one batched pass.

Each agent i has a squashed-Gaussian actor ``a_i = tanh(u)``, ``u ~ N(m_i(o_i), s_i(o_i))``,
twin centralized critics ``Q_i^1, Q_i^2`` with targets, and its own temperature alpha_i.
Critic target: ``y_i = r_i + gamma (1 - done_i) (min_j Q'_i^j(x', a') - alpha_i log pi(a'_i))``
with a' sampled from the current actors; each critic regresses on y_i.  Actor: minimise
``alpha_i log pi(a_i|o_i) - min_j Q_i^j(x, a)`` with agent i's action reparameterised and the
team's other actions as taken.  Temperature: ``-log alpha_i (log pi + H_target)`` with
``H_target = -action_dim`` by default.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from agents.batch import TeamBatch, critic_input
from agents.config import MASACConfig
from agents.losses import (
    alpha_loss,
    masac_actor_loss,
    masac_critic_loss,
    soft_value,
    squashed_gaussian_log_prob,
    td_errors,
    td_target,
)
from agents.networks import TanhActor
from agents.offpolicy import OffPolicyLearner

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class MASAC(OffPolicyLearner):
    config: MASACConfig

    def _build(self) -> None:
        spec, c = self.spec, self.config
        critic_dim = spec.critic_dim(c.critic_input)
        self.actor = self._mlp(spec.obs_dim, 2 * spec.action_dim)
        self.critic1 = self._mlp(critic_dim, 1)
        self.critic2 = self._mlp(critic_dim, 1)
        self.critic1_target = self._target(self.critic1)
        self.critic2_target = self._target(self.critic2)
        self.log_alpha = torch.full(
            (spec.n_agents, 1), float(np.log(c.init_alpha)), device=self.device, requires_grad=True
        )
        self.target_entropy = (
            -float(spec.action_dim) if c.target_entropy is None else c.target_entropy
        )
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr)
        critic_params = [*self.critic1.parameters(), *self.critic2.parameters()]
        self.critic_opt = torch.optim.Adam(critic_params, lr=c.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=c.alpha_lr)
        self._critics = nn.ModuleList([self.critic1, self.critic2])

    def modules(self) -> dict[str, nn.Module]:
        return {
            "actor": self.actor,
            "critic1": self.critic1,
            "critic2": self.critic2,
            "critic1_target": self.critic1_target,
            "critic2_target": self.critic2_target,
        }

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_opt, "critic": self.critic_opt, "alpha": self.alpha_opt}

    def greedy_module(self) -> nn.Module:
        return TanhActor(self.actor, self.spec.action_dim, gaussian=True)

    @property
    def alpha(self) -> Tensor:
        return self.log_alpha.exp()  # (n, 1)

    def _dist(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        mean, log_std = self.actor(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def _sample(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """Reparameterised actions (n, B, 3) and their log-probabilities (n, B)."""
        return self._reparameterised(*self._dist(obs))

    def _reparameterised(self, mean: Tensor, log_std: Tensor) -> tuple[Tensor, Tensor]:
        eps = torch.randn(mean.shape, generator=self.generator, device=mean.device)
        u = mean + log_std.exp() * eps
        return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)

    def _act(self, obs: Tensor, explore: bool, rng: np.random.Generator) -> Tensor:
        mean, log_std = self._dist(obs)
        if not explore:
            return torch.tanh(mean)
        eps = torch.as_tensor(
            rng.standard_normal(mean.shape).astype(np.float32), device=mean.device
        )
        return torch.tanh(mean + log_std.exp() * eps)

    def _update(self, b: TeamBatch) -> dict[str, float]:
        c = self.config
        alpha = self.alpha.detach()
        with torch.no_grad():
            next_a, next_logp = self._sample(b.next_obs)
            x_next = critic_input(b.next_context, self._critic_actions(next_a).transpose(0, 1))
            next_q = torch.minimum(self.critic1_target(x_next), self.critic2_target(x_next))
            y = td_target(
                b.reward, b.done, soft_value(next_q.squeeze(-1), next_logp, alpha), c.gamma
            )
        x = critic_input(b.context, b.actions)
        q1, q2 = self.critic1(x).squeeze(-1), self.critic2(x).squeeze(-1)
        critic_loss, metrics = masac_critic_loss(q1, q2, y, b.mask, b.weights)
        self.last_td_errors = td_errors(torch.minimum(q1, q2), y, b.mask).cpu().numpy()
        metrics["critic_grad_norm"] = self._step(
            critic_loss, self.critic_opt, self._critics, "critic"
        )

        mean, log_std = self._dist(b.obs)
        a, logp = self._reparameterised(mean, log_std)
        with self._frozen(self.critic1, self.critic2):
            q_pi = torch.minimum(
                self._policy_q(self.critic1, b, a), self._policy_q(self.critic2, b, a)
            )
            # The acting policy's greedy action imitates the teacher, not a noisy sample of it.
            imitation, imitation_metrics = self._imitation(
                b, torch.tanh(mean), q_pi, [self.critic1, self.critic2], acted=a
            )
        actor_loss, actor_metrics = masac_actor_loss(q_pi, logp, alpha, b.mask)
        if imitation is not None:
            actor_loss = actor_loss + imitation
        metrics.update(actor_metrics, **imitation_metrics)
        metrics["actor_grad_norm"] = self._step(actor_loss, self.actor_opt, self.actor, "actor")

        if c.learn_alpha:
            a_loss, a_metrics = alpha_loss(self.log_alpha, logp, self.target_entropy, b.mask)
            self.alpha_opt.zero_grad(set_to_none=True)
            self._backward(a_loss)
            self.alpha_opt.step()
            metrics.update(a_metrics)
        else:
            metrics["alpha"] = float(alpha.mean())
        return metrics

    def _update_targets(self) -> None:
        self._soft_update(self.critic1_target, self.critic1, self.config.tau)
        self._soft_update(self.critic2_target, self.critic2, self.config.tau)

    def _extra_state(self) -> dict[str, Any]:
        return {"log_alpha": self.log_alpha.detach().cpu().clone()}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"].to(self.device))
