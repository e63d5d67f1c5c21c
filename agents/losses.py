"""Losses as small functions over agent-major tensors ``(N, B)``; each returns (loss, metrics).

Every per-sample term is weighted by a ``mask`` (N, B): 1 where the agent was alive and acted
at that step, 0 where it was already down (its observation is blank and its action ignored).
Each agent's loss is its own masked mean; the team loss is the sum over agents, so an agent's
gradient does not shrink as the team grows.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from agents.distributions import split_head

Metrics = dict[str, float]


def masked_mean(x: Tensor, mask: Tensor, weights: Tensor | None = None) -> Tensor:
    """Per-agent mean over the batch of ``x`` (N, B) where ``mask`` is 1, summed over agents.

    ``weights`` (B,) are importance weights (prioritized replay): they scale each sample's
    term without changing the count it is averaged over.
    """
    count = mask.sum(dim=1).clamp_min(1.0)
    w = mask if weights is None else mask * weights
    return ((x * w).sum(dim=1) / count).sum()


def td_errors(q: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Mean |TD error| over a sample's active agents (B,): its replay priority."""
    err = (q - target).abs().detach() * mask
    return err.sum(dim=0) / mask.sum(dim=0).clamp_min(1.0)


def td_target(reward: Tensor, done: Tensor, next_value: Tensor, gamma: float) -> Tensor:
    """Bellman target ``r + gamma (1 - done) V(s')`` (paper eq. 7), no gradient."""
    return (reward + gamma * (1.0 - done) * next_value).detach()


def soft_value(next_q_min: Tensor, next_log_prob: Tensor, alpha: Tensor) -> Tensor:
    """Soft state value ``min_j Q_j(s', a') - alpha log pi(a'|o')`` (MASAC critic target)."""
    return next_q_min - alpha * next_log_prob


def maddpg_critic_loss(
    q: Tensor, target: Tensor, mask: Tensor, weights: Tensor | None = None
) -> tuple[Tensor, Metrics]:
    """Squared TD error of eq. 7."""
    loss = masked_mean((q - target) ** 2, mask, weights)
    n = q.shape[0]
    return loss, {"critic_loss": loss.item() / n, "q_mean": masked_mean(q, mask).item() / n}


def maddpg_actor_loss(
    q_of_policy: Tensor, mask: Tensor, pre_tanh: Tensor | None = None, action_reg: float = 0.0
) -> tuple[Tensor, Metrics]:
    """Deterministic policy gradient of eq. 6: ascend Q at the actor's own action.

    With ``action_reg`` the mean square of the actor's pre-tanh outputs ``pre_tanh`` (N, B, 3)
    is added with that weight, as in the MADDPG reference code (1e-3 there): it keeps the
    outputs off tanh's flat tails, where the policy gradient vanishes and the actor freezes.
    """
    n = q_of_policy.shape[0]
    pg = -masked_mean(q_of_policy, mask)
    metrics = {"actor_loss": pg.item() / n}
    if pre_tanh is None or action_reg == 0.0:
        return pg, metrics
    reg = masked_mean(pre_tanh.pow(2).mean(dim=-1), mask)
    metrics["actor_preact_sq"] = reg.item() / n
    return pg + action_reg * reg, metrics


def imitation_loss(
    actions: Tensor, teacher: Tensor, mask: Tensor, keep: Tensor | None = None
) -> tuple[Tensor, Metrics]:
    """Squared distance of the actors' actions (N, B, 3) to a teacher's (behaviour cloning).

    ``keep`` (N, B) selects the samples to imitate (the Q-filter: 1 where the critic values the
    teacher's action above the actor's); the mean still counts every active sample, so the
    term fades as the actor overtakes its teacher instead of growing on the few left.
    """
    dist = (actions - teacher).pow(2).sum(dim=-1)
    n = actions.shape[0]
    loss = masked_mean(dist if keep is None else dist * keep, mask)
    metrics = {
        "imitation_loss": loss.item() / n,
        "teacher_distance": masked_mean(dist.detach(), mask).item() / n,
    }
    if keep is not None:
        metrics["teacher_kept"] = masked_mean(keep, mask).item() / n
    return loss, metrics


def masac_critic_loss(
    q1: Tensor, q2: Tensor, target: Tensor, mask: Tensor, weights: Tensor | None = None
) -> tuple[Tensor, Metrics]:
    """Both critics regress on the same soft target (paper section 3.3, j = 1, 2)."""
    loss = masked_mean((q1 - target) ** 2, mask, weights) + masked_mean(
        (q2 - target) ** 2, mask, weights
    )
    n = q1.shape[0]
    return loss, {
        "critic_loss": loss.item() / (2 * n),
        "q_mean": masked_mean(torch.minimum(q1, q2), mask).item() / n,
    }


def masac_actor_loss(
    q_min: Tensor, log_prob: Tensor, alpha: Tensor, mask: Tensor
) -> tuple[Tensor, Metrics]:
    """``E[alpha log pi(a|o) - min_j Q_j(o, a)]`` with a reparameterised action (eq. 8)."""
    loss = masked_mean(alpha.detach() * log_prob - q_min, mask)
    n = q_min.shape[0]
    return loss, {"actor_loss": loss.item() / n, "entropy": -masked_mean(log_prob, mask).item() / n}


def alpha_loss(
    log_alpha: Tensor, log_prob: Tensor, target_entropy: float, mask: Tensor
) -> tuple[Tensor, Metrics]:
    """Temperature loss ``-log_alpha (log pi + H_target)``: raises alpha while entropy is low.

    ``log_alpha`` is (N, 1), one temperature per agent.
    """
    loss = -masked_mean(log_alpha * (log_prob.detach() + target_entropy), mask)
    return loss, {"alpha": log_alpha.detach().exp().mean().item()}


def squashed_gaussian_log_prob(pre_tanh: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """log pi(a) of ``a = tanh(u)``, ``u ~ N(mean, std)``, summed over action dimensions.

    Uses ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``, which stays finite where
    ``tanh(u)`` rounds to +/-1.
    """
    var = torch.exp(2.0 * log_std)
    gauss = -((pre_tanh - mean) ** 2) / (2.0 * var) - log_std - 0.5 * math.log(2.0 * math.pi)
    correction = 2.0 * (math.log(2.0) - pre_tanh - torch.nn.functional.softplus(-2.0 * pre_tanh))
    return (gauss - correction).sum(dim=-1)


# -- on-policy (PPO) losses, over the flat samples of a minibatch (M,) ----------------------


def ppo_policy_loss(
    log_prob: Tensor, behaviour_log_prob: Tensor, advantages: Tensor, clip_ratio: float
) -> tuple[Tensor, Metrics]:
    """PPO's clipped surrogate ``-E[min(rho A, clip(rho, 1 -/+ eps) A)]``, with the ratio
    ``rho = pi(a|o) / pi_behaviour(a|o)`` against the policy that collected the data."""
    log_ratio = log_prob - behaviour_log_prob
    ratio = log_ratio.exp()
    surrogate = torch.minimum(
        ratio * advantages, ratio.clamp(1.0 - clip_ratio, 1.0 + clip_ratio) * advantages
    )
    loss = -surrogate.mean()
    with torch.no_grad():
        # The low-variance KL estimator (r - 1) - log r of Schulman's "Approximating KL".
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clipped = ((ratio - 1.0).abs() > clip_ratio).float().mean()
    return loss, {
        "policy_loss": loss.item(),
        "approx_kl": approx_kl.item(),
        "clip_fraction": clipped.item(),
    }


def ppo_value_loss(
    value: Tensor, behaviour_value: Tensor, target: Tensor, clip: float
) -> tuple[Tensor, Metrics]:
    """``0.5 E[(V - R)^2]``; with ``clip > 0`` the larger of that and the error of the value
    moved at most ``clip`` from the behaviour value (MAPPO's clipped value loss)."""
    err = (value - target) ** 2
    if clip > 0:
        moved = behaviour_value + (value - behaviour_value).clamp(-clip, clip)
        err = torch.maximum(err, (moved - target) ** 2)
    loss = 0.5 * err.mean()
    return loss, {"value_loss": loss.item()}


def ppo_imitation_loss(head: Tensor, teacher: Tensor, columns: Tensor) -> tuple[Tensor, Metrics]:
    """Behaviour cloning of a teacher's actions (M, 3) by a PPO policy head (M, 3), summed
    over the action ``columns`` kept (a 0/1 mask (3,)) and averaged over the samples: the
    squared distance of the turn and thrust Gaussians' means to the teacher's commands, and
    the jammer switch's cross-entropy against the teacher's (on where > 0).

    The Gaussians' std is left to the surrogate and the entropy bonus.  ``teacher_distance``
    is the squared distance of the policy's most likely simulator action to the teacher's
    on the same columns (the jammer as +1 / -1), the number to watch fall.
    """
    mean, logit = split_head(head)
    sq = (mean - teacher[..., :-1]).pow(2)
    on = teacher[..., -1] > 0
    switch = torch.nn.functional.softplus(torch.where(on, -logit, logit))
    per_sample = (torch.cat([sq, switch.unsqueeze(-1)], dim=-1) * columns).sum(dim=-1)
    loss = per_sample.mean()
    with torch.no_grad():
        acted = torch.cat([mean.clamp(-1.0, 1.0), torch.where(logit > 0, 1.0, -1.0)[..., None]], -1)
        distance = ((acted - teacher).pow(2) * columns).sum(dim=-1).mean()
    return loss, {"imitation_loss": loss.item(), "teacher_distance": distance.item()}


def explained_variance(prediction: Tensor, target: Tensor) -> float:
    """``1 - Var[target - prediction] / Var[target]``: 1 is a perfect value, 0 a constant."""
    var = target.var()
    if var.item() == 0:
        return math.nan
    return float(1.0 - (target - prediction).var() / var)
