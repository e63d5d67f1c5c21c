"""Losses on tiny hand-computed batches."""

import math

import pytest
import torch

from agents.losses import (
    alpha_loss,
    imitation_loss,
    maddpg_actor_loss,
    maddpg_critic_loss,
    masac_actor_loss,
    masac_critic_loss,
    masked_mean,
    soft_value,
    squashed_gaussian_log_prob,
    td_target,
)
from agents.networks import StackedMLP, polyak_update

pytestmark = pytest.mark.in_process


def t(*rows):
    return torch.tensor(rows, dtype=torch.float64)


def test_td_target_masks_terminal_steps():
    r, done, v = t([1.0, 2.0, -1.0]), t([0.0, 1.0, 0.0]), t([10.0, 10.0, 4.0])
    y = td_target(r, done, v, gamma=0.9)
    assert y[0].tolist() == pytest.approx([1.0 + 9.0, 2.0, -1.0 + 3.6])


def test_masked_mean_is_per_agent_then_summed():
    x = t([1.0, 3.0, 100.0], [2.0, 2.0, 2.0])
    mask = t([1.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    assert masked_mean(x, mask).item() == pytest.approx(2.0 + 2.0)


def test_maddpg_critic_loss_hand_computed():
    q, y, mask = t([1.0, 2.0]), t([0.0, 4.0]), t([1.0, 1.0])
    loss, m = maddpg_critic_loss(q, y, mask)
    assert loss.item() == pytest.approx((1.0 + 4.0) / 2)
    assert m["q_mean"] == pytest.approx(1.5)


def test_maddpg_actor_loss_ascends_q():
    q = t([1.0, 3.0]).requires_grad_()
    loss, _ = maddpg_actor_loss(q, t([1.0, 1.0]))
    loss.backward()
    assert loss.item() == pytest.approx(-2.0)
    assert q.grad.tolist() == [[-0.5, -0.5]]


def test_maddpg_action_regulariser_hand_computed():
    # One agent, two samples, the second masked out; pre-tanh outputs of 3 action dims.
    q = t([1.0, 3.0])
    pre = torch.tensor([[[1.0, 2.0, 2.0], [9.0, 9.0, 9.0]]], requires_grad=True)
    loss, metrics = maddpg_actor_loss(q, t([1.0, 0.0]), pre, action_reg=0.1)
    # policy term -1 (the masked sample ignored) + 0.1 * mean(1, 4, 4) = -1 + 0.3
    assert loss.item() == pytest.approx(-0.7)
    assert metrics["actor_loss"] == pytest.approx(-1.0)
    assert metrics["actor_preact_sq"] == pytest.approx(3.0)
    loss.backward()  # d/dpre of 0.1 * (p1^2 + p2^2 + p3^2) / 3 = 0.2 p / 3; none for the masked
    assert pre.grad[0, 0].tolist() == pytest.approx([0.2 / 3, 0.4 / 3, 0.4 / 3])
    assert pre.grad[0, 1].tolist() == [0.0, 0.0, 0.0]


def test_twin_q_minimum_enters_the_soft_target():
    q1, q2 = t([3.0, -1.0]), t([2.0, 5.0])
    logp, alpha = t([-1.0, 0.5]), t([0.2])
    v = soft_value(torch.minimum(q1, q2), logp, alpha)
    assert v[0].tolist() == pytest.approx([2.0 + 0.2, -1.0 - 0.1])
    y = td_target(t([1.0, 1.0]), t([0.0, 1.0]), v, gamma=0.5)
    assert y[0].tolist() == pytest.approx([1.0 + 0.5 * 2.2, 1.0])


def test_masac_critic_loss_sums_both_critics():
    loss, _ = masac_critic_loss(t([1.0]), t([3.0]), t([2.0]), t([1.0]))
    assert loss.item() == pytest.approx(1.0 + 1.0)


def test_masac_actor_loss_entropy_term():
    q_min, logp, alpha = t([1.0, 2.0]), t([-2.0, -1.0]), t([0.5])
    loss, m = masac_actor_loss(q_min, logp, alpha, t([1.0, 1.0]))
    assert loss.item() == pytest.approx(((0.5 * -2 - 1) + (0.5 * -1 - 2)) / 2)
    assert m["entropy"] == pytest.approx(1.5)


def test_alpha_loss_raises_alpha_when_entropy_is_below_target():
    log_alpha = torch.zeros(1, 1, dtype=torch.float64, requires_grad=True)
    logp = t([1.0, 1.0])  # entropy -1, target 0: too little entropy
    loss, _ = alpha_loss(log_alpha, logp, target_entropy=0.0, mask=t([1.0, 1.0]))
    loss.backward()
    assert log_alpha.grad.item() < 0  # gradient descent increases log alpha


def test_squashed_gaussian_log_prob_matches_change_of_variables():
    mean, log_std = torch.tensor([[0.3]]), torch.tensor([[-0.5]])
    u = torch.tensor([[0.8]])
    normal = torch.distributions.Normal(mean, log_std.exp())
    expected = normal.log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)
    got = squashed_gaussian_log_prob(u, mean, log_std)
    assert got.item() == pytest.approx(expected.item(), rel=1e-5)
    big = squashed_gaussian_log_prob(torch.tensor([[30.0]]), mean, log_std)
    assert math.isfinite(big.item())


def test_polyak_update_arithmetic():
    online, target = StackedMLP(2, 3, 1, (4,)), StackedMLP(2, 3, 1, (4,))
    before = [p.clone() for p in target.parameters()]
    polyak_update(target, online, 0.01)
    for b, o, p in zip(before, online.parameters(), target.parameters(), strict=True):
        torch.testing.assert_close(p, 0.99 * b + 0.01 * o)


def test_imitation_loss_hand_computed_with_the_mask_and_the_filter():
    # Two agents, two samples; agent 1's second sample is masked out.
    actions = torch.tensor(
        [[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], [[0.5, 0.0, 0.0], [9.0, 9.0, 9.0]]],
        dtype=torch.float64,
        requires_grad=True,
    )
    teacher = torch.tensor(
        [[[1.0, 0.0, 0.0], [1.0, -1.0, 1.0]], [[-0.5, 0.0, 0.0], [0.0, 0.0, 0.0]]],
        dtype=torch.float64,
    )
    mask = t([1.0, 1.0], [1.0, 0.0])
    # squared distances: agent 0 (1, 4), agent 1 (1, masked)
    loss, m = imitation_loss(actions, teacher, mask)
    assert loss.item() == pytest.approx((1 + 4) / 2 + 1)
    assert m["teacher_distance"] == pytest.approx(((1 + 4) / 2 + 1) / 2)
    # The filter drops agent 0's first sample but still averages over both of its samples.
    keep = t([0.0, 1.0], [1.0, 1.0])
    loss, m = imitation_loss(actions, teacher, mask, keep)
    assert loss.item() == pytest.approx(4 / 2 + 1)
    assert m["teacher_kept"] == pytest.approx((0.5 + 1.0) / 2)
    loss.backward()
    # d/da of (a - a_T)^2 / count: agent 0's dropped sample gets no gradient
    assert actions.grad[0, 0].tolist() == [0.0, 0.0, 0.0]
    assert actions.grad[0, 1].tolist() == pytest.approx([0.0, 2 * 2 / 2, 0.0])
    assert actions.grad[1, 0].tolist() == pytest.approx([2 * 1.0, 0.0, 0.0])
    assert actions.grad[1, 1].tolist() == [0.0, 0.0, 0.0]
