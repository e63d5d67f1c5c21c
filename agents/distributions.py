"""The on-policy learners' action distribution: one suitable distribution per action column.

A UAV's action has three columns (``agents.batch.ACTIONS``): turn, thrust and jammer.  The
simulator reads turn and thrust as continuous commands in [-1, 1] and the jammer as a switch
(on where > 0), so the policy is

  turn, thrust  independent Gaussians N(mean, std), the std a learned parameter per column
                (state-independent, as in PPO's reference implementations); the sample is
                clipped to [-1, 1] by the simulator, its log-probability is the Gaussian's
  jammer        a Bernoulli switch with probability sigmoid(logit): 1 = on

A policy network's head is ``(..., 3)``: the two means and the jammer's logit.  A *raw*
action is what the distribution samples, ``(..., 3)`` with the Gaussian samples unclipped and
the jammer as 0/1; ``env_actions`` turns it into what the simulator takes.  Randomness comes
from the numpy generator the caller passes (as for MADDPG's and MASAC's exploration), so a
run stays reproducible from its seed.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

CONTINUOUS = 2  # turn and thrust: the Gaussian columns; the jammer follows them
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def split_head(head: Tensor) -> tuple[Tensor, Tensor]:
    """The Gaussian means (..., 2) and the jammer logit (...) of a policy head (..., 3)."""
    return head[..., :CONTINUOUS], head[..., CONTINUOUS]


def sample(head: Tensor, log_std: Tensor, rng: np.random.Generator) -> tuple[Tensor, Tensor]:
    """A raw action (..., 3) drawn from the policy and its log-probability (...)."""
    mean, logit = split_head(head)
    noise = torch.as_tensor(rng.standard_normal(mean.shape).astype(np.float32), device=head.device)
    uniform = torch.as_tensor(rng.random(logit.shape).astype(np.float32), device=head.device)
    cont = mean + noise * log_std.exp()
    jam = (uniform < torch.sigmoid(logit)).to(head.dtype)
    raw = torch.cat([cont, jam.unsqueeze(-1)], dim=-1)
    return raw, log_prob(head, log_std, raw)


def mode(head: Tensor) -> Tensor:
    """The most likely raw action (..., 3): the Gaussian means, the jammer on if p > 1/2."""
    mean, logit = split_head(head)
    return torch.cat([mean, (logit > 0).to(head.dtype).unsqueeze(-1)], dim=-1)


def log_prob(head: Tensor, log_std: Tensor, raw: Tensor) -> Tensor:
    """log pi(raw) (...): the two Gaussians' and the jammer switch's, summed."""
    mean, logit = split_head(head)
    z = (raw[..., :CONTINUOUS] - mean) * torch.exp(-log_std)
    gauss = (-0.5 * z * z - log_std - _LOG_SQRT_2PI).sum(dim=-1)
    on = raw[..., CONTINUOUS]
    # log sigmoid(l) for on, log sigmoid(-l) for off, finite for any logit.
    switch = -torch.nn.functional.softplus(torch.where(on > 0.5, -logit, logit))
    return gauss + switch


def entropy(head: Tensor, log_std: Tensor) -> Tensor:
    """Entropy (...) of the policy at ``head``: the Gaussians' (state-independent) and the
    jammer switch's, summed."""
    _, logit = split_head(head)
    gauss = (log_std + 0.5 + _LOG_SQRT_2PI).sum(dim=-1)
    p = torch.sigmoid(logit)
    # -p log p - (1 - p) log(1 - p) with log p = -softplus(-l), log(1 - p) = -softplus(l)
    switch = p * torch.nn.functional.softplus(-logit) + (1.0 - p) * torch.nn.functional.softplus(
        logit
    )
    return gauss + switch


def env_actions(raw: Tensor) -> Tensor:
    """What the simulator takes (..., 3): turn and thrust clipped to [-1, 1], the jammer as
    +1 (on) or -1 (off)."""
    cont = raw[..., :CONTINUOUS].clamp(-1.0, 1.0)
    jam = raw[..., CONTINUOUS:] * 2.0 - 1.0
    return torch.cat([cont, jam], dim=-1)
