"""MAPPO and IPPO: the distribution, GAE, normalisation, the losses, the update, what is refused."""

import dataclasses
import math
from copy import deepcopy

import numpy as np
import pytest
import torch

from agents import distributions as dist
from agents.batch import TeamSpec
from agents.losses import (
    explained_variance,
    ppo_imitation_loss,
    ppo_policy_loss,
    ppo_value_loss,
)
from agents.networks import SharedMLP
from agents.normalize import RunningNorm
from agents.ppo import IPPO, MAPPO, value_inputs
from agents.ppo_config import IPPOConfig, MAPPOConfig
from agents.segments import ActStep, Segment, SegmentRecorder, gae, team_rewards

pytestmark = pytest.mark.in_process

N, OBS, S = 3, 12, 20
SPEC = TeamSpec("red", 0, N, 3, OBS, S)
SMALL = dict(hidden=(16, 16), epochs=4)


def heads(shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, 3, generator=g) * 2.0


# -- the action distribution -------------------------------------------------------------


def test_log_prob_and_entropy_are_those_of_two_gaussians_and_a_bernoulli():
    head = heads((50,))
    log_std = torch.tensor([-0.3, 0.4])
    raw, logp = dist.sample(head, log_std, np.random.default_rng(1))
    normal = torch.distributions.Normal(head[:, :2], log_std.exp())
    bern = torch.distributions.Bernoulli(logits=head[:, 2])
    want = normal.log_prob(raw[:, :2]).sum(-1) + bern.log_prob(raw[:, 2])
    torch.testing.assert_close(logp, want)
    torch.testing.assert_close(dist.log_prob(head, log_std, raw), want)
    torch.testing.assert_close(
        dist.entropy(head, log_std), normal.entropy().sum(-1) + bern.entropy()
    )
    assert set(raw[:, 2].tolist()) <= {0.0, 1.0}


def test_sampling_follows_the_generator_and_the_jammer_probability():
    head = torch.zeros(20_000, 3)
    head[:, 2] = math.log(0.2 / 0.8)  # p(on) = 0.2
    log_std = torch.tensor([0.0, -1.0])
    a, _ = dist.sample(head, log_std, np.random.default_rng(5))
    b, _ = dist.sample(head, log_std, np.random.default_rng(5))
    assert torch.equal(a, b)
    assert a[:, 2].mean().item() == pytest.approx(0.2, abs=0.01)
    assert a[:, 1].std().item() == pytest.approx(math.exp(-1.0), rel=0.03)


def test_env_actions_clip_the_gaussians_and_switch_the_jammer():
    raw = torch.tensor([[1.7, -0.5, 1.0], [-3.0, 0.2, 0.0]])
    out = dist.env_actions(raw)
    torch.testing.assert_close(out, torch.tensor([[1.0, -0.5, 1.0], [-1.0, 0.2, -1.0]]))
    head = torch.tensor([[0.3, -0.2, 0.1], [0.0, 2.0, -0.1]])
    torch.testing.assert_close(dist.mode(head), torch.tensor([[0.3, -0.2, 1.0], [0.0, 2.0, 0.0]]))


# -- segments: team rewards and GAE, by hand ----------------------------------------------


def test_team_reward_mixes_in_the_mean_of_the_uavs_that_acted():
    reward = np.array([[1.0, 3.0, 100.0]])
    active = np.array([[True, True, False]])
    np.testing.assert_allclose(team_rewards(reward, active, 0.0), [[1.0, 3.0, 0.0]])
    np.testing.assert_allclose(team_rewards(reward, active, 1.0), [[2.0, 2.0, 0.0]])
    np.testing.assert_allclose(team_rewards(reward, active, 0.5), [[1.5, 2.5, 0.0]])


def test_gae_by_hand_with_a_death_and_a_reset_inside_the_segment():
    g, lam = 0.9, 0.5
    # One battle, two UAVs, four steps.  UAV 0 dies at step 1 (done), is down at step 2 and
    # is back at step 3 (a new episode); UAV 1 lives through and bootstraps at the end.
    reward = np.array([[[1.0, 0.0]], [[-1.0, 0.0]], [[0.0, 0.0]], [[2.0, 1.0]]])
    value = np.array([[[0.5, 1.0]], [[0.2, 1.0]], [[9.0, 1.0]], [[0.3, 1.0]]])
    done = np.zeros((4, 1, 2), dtype=bool)
    done[1, 0, 0] = True
    active = np.ones((4, 1, 2), dtype=bool)
    active[2, 0, 0] = False
    last = np.array([[0.7, 2.0]])
    adv, ret = gae(reward, value, done, active, last, g, lam)
    # UAV 0: the step-3 episode bootstraps from last; step 1 is terminal; step 2 is blank.
    a3 = 2.0 + g * 0.7 - 0.3
    a1 = -1.0 - 0.2
    a0 = (1.0 + g * 0.2 - 0.5) + g * lam * a1
    np.testing.assert_allclose(adv[:, 0, 0], [a0, a1, 0.0, a3], rtol=1e-6)
    # UAV 1: deltas 0.9*1 - 1 = -0.1 (steps 0-2) and 1 + 0.9*2 - 1 = 1.8 (step 3).
    d = [-0.1, -0.1, -0.1, 1.8]
    want, running = [], 0.0
    for t in reversed(range(4)):
        running = d[t] + g * lam * running
        want.append(running)
    np.testing.assert_allclose(adv[:, 0, 1], want[::-1], rtol=1e-5)
    np.testing.assert_allclose(ret, adv + value, rtol=1e-6)


def test_a_recorder_builds_a_time_major_segment_and_resumes_mid_way():
    rec = SegmentRecorder("red", SPEC, steps=3)
    rng = np.random.default_rng(0)

    def step(r):
        obs = rng.uniform(-1, 1, (4, N, OBS))
        state = rng.uniform(-1, 1, (4, S))
        act = ActStep(
            actions=np.zeros((4, N, 3)),
            raw=np.zeros((4, N, 3)),
            log_prob=np.zeros((4, N)),
            value=np.full((4, N), float(r.recorded)),
        )
        r.act(obs, state, act)
        r.outcome(np.ones((4, N)), np.zeros((4, N), bool), np.ones((4, N), bool))

    step(rec)
    saved = rec.state_dict()
    other = SegmentRecorder("red", SPEC, steps=3)
    other.load_state_dict(saved)
    assert other.recorded == 1
    with pytest.raises(RuntimeError, match="1 of 3 steps"):
        other.finish(np.zeros((4, N)))
    step(other)
    step(other)
    seg = other.finish(np.zeros((4, N)), version=7)
    assert seg.obs.shape == (3, 4, N, OBS) and seg.state.shape == (3, 4, S)
    assert seg.version == 7 and seg.steps == 3 and seg.battles == 4
    assert other.recorded == 0


def test_a_segment_is_labelled_at_every_step_or_at_none():
    rec = SegmentRecorder("red", SPEC, steps=2)
    label = np.full((4, N, 3), 0.5)

    def step(teacher):
        act = ActStep(np.zeros((4, N, 3)), np.zeros((4, N, 3)), np.zeros((4, N)), np.zeros((4, N)))
        rec.act(np.zeros((4, N, OBS)), np.zeros((4, S)), act, teacher)
        rec.outcome(np.ones((4, N)), np.zeros((4, N), bool), np.ones((4, N), bool))

    step(label)
    assert rec.labelled
    with pytest.raises(RuntimeError, match="labelled by its first step"):
        step(None)
    assert rec.recorded == 1  # the refused step recorded nothing
    step(label)
    assert rec.finish(np.zeros((4, N))).teacher.shape == (2, 4, N, 3)
    step(None)  # the next segment may go unlabelled (the teacher's weight reached 0) ...
    with pytest.raises(RuntimeError, match="unlabelled by its first step"):
        step(label)
    saved = rec.state_dict()
    step(None)
    assert rec.finish(np.zeros((4, N))).teacher is None  # ... and holds no label row
    rec.load_state_dict(saved)  # a checkpoint of the unlabelled segment in progress
    assert not rec.labelled and rec.recorded == 1


# -- normalisation -------------------------------------------------------------------------


def test_running_norm_merges_batches_into_the_whole_data_statistics():
    x = torch.randn(1000, 4, dtype=torch.float64) * torch.tensor([1.0, 5.0, 0.1, 2.0]) + 3.0
    norm = RunningNorm(4)
    for part in torch.split(x, [1, 299, 400, 300]):
        norm.update(part)
    torch.testing.assert_close(norm.mean, x.mean(0))
    torch.testing.assert_close(norm.var, x.var(0, unbiased=False))
    y = norm(x.float())
    assert y.mean(0).abs().max() < 1e-4 and (y.std(0) - 1).abs().max() < 1e-2
    torch.testing.assert_close(norm.denormalize(y), x.float(), atol=1e-4, rtol=1e-4)
    off = RunningNorm(4, enabled=False)
    off.update(x)
    assert off.count.item() == 0 and torch.equal(off(x), x)


# -- losses --------------------------------------------------------------------------------


def test_clipped_surrogate_by_hand():
    adv = torch.tensor([1.0, 1.0, -1.0, -1.0])
    ratio = torch.tensor([1.5, 0.5, 1.5, 0.5])
    loss, m = ppo_policy_loss(ratio.log(), torch.zeros(4), adv, 0.2)
    # min(r A, clip(r) A): 1.2, 0.5, -1.5, -0.8
    assert loss.item() == pytest.approx(-(1.2 + 0.5 - 1.5 - 0.8) / 4)
    assert m["clip_fraction"] == 1.0
    fresh, m = ppo_policy_loss(torch.zeros(4), torch.zeros(4), adv, 0.2)
    assert fresh.item() == 0.0 and m["approx_kl"] == 0.0 and m["clip_fraction"] == 0.0


def test_clipped_value_loss_by_hand():
    v, old, target = torch.tensor([2.0]), torch.tensor([0.0]), torch.tensor([3.0])
    loss, _ = ppo_value_loss(v, old, target, clip=0.5)
    assert loss.item() == pytest.approx(0.5 * (0.5 - 3.0) ** 2)  # the clipped error is larger
    loss, _ = ppo_value_loss(v, old, target, clip=0.0)
    assert loss.item() == pytest.approx(0.5)
    t = torch.tensor([1.0, 2.0, 4.0])
    assert explained_variance(t, t) == 1.0
    assert explained_variance(torch.full((3,), t.mean().item()), t) == pytest.approx(0.0)


def test_shared_network_on_flat_samples_equals_the_agent_major_call():
    net = SharedMLP(N, OBS, 3, (8,))
    x = torch.randn(N, 5, OBS)
    full = net(x)  # (n, B, 3)
    ids = torch.tensor([2, 0, 1, 2])
    cols = torch.tensor([4, 1, 3, 0])
    torch.testing.assert_close(net.forward_ids(x[ids, cols], ids), full[ids, cols])


def test_value_inputs_for_each_mode():
    obs, state = torch.randn(N, 4, OBS), torch.randn(4, S)
    assert torch.equal(value_inputs(obs, state, "own_obs"), obs)
    st = value_inputs(obs, state, "state")
    assert st.shape == (N, 4, S + OBS) and torch.equal(st[1, :, :S], state)
    team = value_inputs(obs, state, "team_obs")
    assert team.shape == (N, 4, N * OBS) and torch.equal(team[0], team[2])
    assert torch.equal(team[0, 3, OBS : 2 * OBS], obs[1, 3])


# -- the learner ---------------------------------------------------------------------------


def bandit_segment(learner, rng, steps=8, battles=64):
    """One-step episodes where jamming pays +1 and turning right (turn > 0) pays +1."""
    n = learner.spec.n_agents
    obs = rng.uniform(-1, 1, (steps, battles, n, OBS)).astype(np.float32)
    state = rng.uniform(-1, 1, (steps, battles, S)).astype(np.float32)
    parts = [learner.explore(obs[t], state[t], rng) for t in range(steps)]
    raw = np.stack([p.raw for p in parts])
    reward = (raw[..., 2] > 0.5).astype(np.float32) + (raw[..., 0] > 0).astype(np.float32)
    return Segment(
        team="red",
        version=0,
        obs=obs,
        state=state,
        raw=raw,
        log_prob=np.stack([p.log_prob for p in parts]),
        value=np.stack([p.value for p in parts]),
        reward=reward,
        done=np.ones((steps, battles, n), bool),
        active=rng.random((steps, battles, n)) < 0.8,
        last_value=np.zeros((battles, n), np.float32),
    )


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda: MAPPO(MAPPOConfig(**SMALL), SPEC, device="cpu"), id="mappo-state"),
        pytest.param(
            lambda: MAPPO(MAPPOConfig(value_input="team_obs", **SMALL), SPEC, device="cpu"),
            id="mappo-team_obs",
        ),
        pytest.param(lambda: IPPO(IPPOConfig(**SMALL), SPEC, device="cpu"), id="ippo"),
    ],
)
def test_updates_move_the_policy_to_the_actions_that_pay(make):
    learner = make()
    rng = np.random.default_rng(0)
    probe = torch.as_tensor(rng.uniform(-1, 1, (N, 256, OBS)), dtype=torch.float32)

    def behaviour():
        with torch.no_grad():
            head = learner.actor(probe)
        return torch.sigmoid(head[..., 2]).mean().item(), head[..., 0].mean().item()

    p0, turn0 = behaviour()
    first = learner.learn([bandit_segment(learner, rng)])
    # Fresh data and the statistics it was collected with: the ratio starts at exactly 1.
    assert first["segments"] == 1 and first["samples"] > 0
    for _ in range(15):
        metrics = learner.learn([bandit_segment(learner, rng)])
    p1, turn1 = behaviour()
    assert p1 > p0 + 0.2 and turn1 > turn0 + 0.2
    assert learner.updates == 16 and np.isfinite(metrics["value_loss"])
    # The value learned the mean payoff (the actions, not the observations, decide it).
    last = bandit_segment(learner, rng)
    payoff = team_rewards(last.reward, last.active, learner.config.team_reward)[last.active]
    assert last.value[last.active].mean() == pytest.approx(payoff.mean(), abs=0.25)
    assert learner.actor.norm.count.item() > 0  # observation statistics follow the data


def test_the_first_minibatch_of_fresh_data_has_ratio_one():
    learner = MAPPO(MAPPOConfig(**{**SMALL, "epochs": 1, "minibatches": 1}), SPEC, device="cpu")
    rng = np.random.default_rng(3)
    learner.learn([bandit_segment(learner, rng)])  # the statistics now hold data
    m = learner.learn([bandit_segment(learner, rng)])
    assert m["approx_kl"] == pytest.approx(0.0, abs=1e-6) and m["clip_fraction"] == 0.0


def test_learning_rates_anneal_with_environment_steps():
    learner = MAPPO(
        MAPPOConfig(actor_lr=1e-3, critic_lr=2e-3, lr_anneal_steps=100, lr_final_fraction=0.5),
        SPEC,
        device="cpu",
    )
    assert learner.learning_rates() == (1e-3, 2e-3)
    learner.observe_env_steps(50)
    assert learner.learning_rates() == pytest.approx((7.5e-4, 1.5e-3))
    learner.observe_env_steps(500)
    assert learner.learning_rates() == pytest.approx((5e-4, 1e-3))


def test_weights_carry_the_normalisation_and_the_value_to_a_worker_copy():
    learner = MAPPO(MAPPOConfig(**SMALL), SPEC, device="cpu", seed=1)
    rng = np.random.default_rng(0)
    learner.learn([bandit_segment(learner, rng)])
    worker = MAPPO(MAPPOConfig(**SMALL), SPEC, device="cpu", seed=2)
    worker.set_weights(learner.get_weights())
    obs = rng.uniform(-1, 1, (10, N, OBS)).astype(np.float32)
    state = rng.uniform(-1, 1, (10, S)).astype(np.float32)
    np.testing.assert_array_equal(
        worker.act(obs, False, rng), learner.act(obs, False, np.random.default_rng(0))
    )
    np.testing.assert_array_equal(worker.values(obs, state), learner.values(obs, state))
    a = worker.explore(obs, state, np.random.default_rng(9))
    b = learner.explore(obs, state, np.random.default_rng(9))
    np.testing.assert_array_equal(a.raw, b.raw)
    np.testing.assert_array_equal(a.log_prob, b.log_prob)


def test_a_checkpoint_restores_the_learner_exactly():
    make = lambda: MAPPO(MAPPOConfig(**SMALL), SPEC, device="cpu", seed=4)  # noqa: E731
    learner = make()
    rng = np.random.default_rng(0)
    learner.learn([bandit_segment(learner, rng)])
    # As a checkpoint file holds it: a copy (a live state_dict aliases the optimiser's state).
    state = deepcopy(learner.state_dict())
    seg = bandit_segment(learner, np.random.default_rng(1))
    copy = make()
    copy.load_state_dict(state)
    learner.learn([seg])
    copy.learn([seg])
    for a, b in zip(
        learner.actor.state_dict().values(), copy.actor.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)
    for a, b in zip(
        learner.critic.state_dict().values(), copy.critic.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)


@pytest.mark.parametrize(
    ("saved", "loading", "match"),
    [
        (
            lambda: MAPPO(MAPPOConfig(**SMALL), SPEC, device="cpu"),
            lambda: IPPO(IPPOConfig(**SMALL), SPEC, device="cpu"),
            "algorithm 'mappo', this learner is 'ippo'",
        ),
        (
            lambda: MAPPO(MAPPOConfig(obs_norm=False, **SMALL), SPEC, device="cpu"),
            lambda: MAPPO(MAPPOConfig(**SMALL), SPEC, device="cpu"),
            "obs_norm=False, this learner has True",
        ),
        (
            lambda: MAPPO(MAPPOConfig(value_input="team_obs", **SMALL), SPEC, device="cpu"),
            lambda: MAPPO(MAPPOConfig(**SMALL), SPEC, device="cpu"),
            "value_input='team_obs'",
        ),
    ],
)
def test_a_checkpoint_of_another_algorithm_or_normalisation_is_refused(saved, loading, match):
    with pytest.raises(ValueError, match=match):
        loading().load_state_dict(saved().state_dict())


def test_a_segment_of_another_team_size_is_refused():
    learner = MAPPO(MAPPOConfig(**SMALL), SPEC, device="cpu")
    other = MAPPO(MAPPOConfig(**SMALL), TeamSpec("red", 0, 2, 3, OBS, S), device="cpu")
    with pytest.raises(ValueError, match="segment of team red holds observations"):
        learner.learn([bandit_segment(other, np.random.default_rng(0))])


def test_max_log_std_caps_the_noise_that_the_entropy_bonus_widens():
    # A large entropy bonus on a payoff that ignores the continuous actions widens the
    # Gaussians every step; the cap holds them at max_log_std, uncapped they pass it.
    config = {**SMALL, "entropy_coef": 1.0, "actor_lr": 0.05}
    capped = MAPPO(MAPPOConfig(**config, max_log_std=-0.2), SPEC, device="cpu", seed=0)
    free = MAPPO(MAPPOConfig(**config), SPEC, device="cpu", seed=0)
    rng = np.random.default_rng(0)
    for _ in range(4):
        capped.learn([bandit_segment(capped, rng)])
        free.learn([bandit_segment(free, rng)])
    assert capped.actor.log_std.detach().tolist() == pytest.approx([-0.2, -0.2])
    assert free.actor.log_std.detach().min().item() > 0.0
    # Projected, not frozen: with a negative bonus (a pull towards less noise) it falls again.
    capped.config = capped.config.model_copy(update={"entropy_coef": -1.0})
    capped.learn([bandit_segment(capped, rng)])
    assert capped.actor.log_std.detach().max().item() < -0.25


def test_max_log_std_below_the_initial_std_is_refused():
    with pytest.raises(ValueError, match=r"init_log_std \(-0.5\) must be at most max_log_std"):
        MAPPOConfig(max_log_std=-1.0)
    with pytest.raises(ValueError, match="max_log_std"):
        MAPPOConfig(max_log_std=3.0)


# -- a teacher rung (behaviour cloning beside the surrogate) -----------------------------------


def test_the_imitation_loss_by_hand():
    head = torch.tensor([[0.5, -2.0, 1.0], [0.0, 0.3, -0.4]])
    teacher = torch.tensor([[1.0, -1.0, 1.0], [-0.5, 1.0, -1.0]])
    every = torch.ones(3)
    loss, m = ppo_imitation_loss(head, teacher, every)
    softplus = lambda x: math.log1p(math.exp(x))  # noqa: E731
    # Sample 0: (0.5-1)^2 + (-2+1)^2 + log(1 + e^-1) (on, logit 1); sample 1: 0.25 + 0.49 +
    # log(1 + e^-0.4) (off, logit -0.4).
    want = (0.25 + 1.0 + softplus(-1.0) + 0.25 + 0.49 + softplus(-0.4)) / 2
    assert loss.item() == pytest.approx(want, rel=1e-6)
    # The acting distance: the means clipped (-2 acts as -1), the jammer as +1 / -1.
    assert m["teacher_distance"] == pytest.approx((0.25 + 0.0 + 0.0 + 0.25 + 0.49 + 0.0) / 2)
    turn_only, _ = ppo_imitation_loss(head, teacher, torch.tensor([1.0, 0.0, 0.0]))
    assert turn_only.item() == pytest.approx((0.25 + 0.25) / 2)


def taught(segment, label):
    """The segment with a constant teacher action on every step."""
    labels = np.broadcast_to(np.asarray(label, np.float32), (*segment.active.shape, 3))
    return dataclasses.replace(segment, teacher=labels.copy())


def test_the_teacher_term_pulls_the_policy_to_the_teachers_actions_and_decays():
    # The bandit pays for turning right and jamming; the teacher turns left, full thrust,
    # jammer off. Taught, the policy follows the teacher against the payoff; untaught it
    # follows the payoff; once the weight has decayed to 0 the term is skipped.
    label = [-0.8, 1.0, -1.0]
    config = {**SMALL, "teacher": "tactical", "teacher_weight": 5.0, "actor_lr": 3e-3}
    pupil = MAPPO(MAPPOConfig(**config, teacher_decay_steps=10**6), SPEC, device="cpu", seed=0)
    free = MAPPO(MAPPOConfig(**{**config, "teacher": None}), SPEC, device="cpu", seed=0)
    rng = np.random.default_rng(0)
    probe = torch.as_tensor(rng.uniform(-1, 1, (N, 256, OBS)), dtype=torch.float32)
    first = pupil.learn([taught(bandit_segment(pupil, rng), label)])
    for _ in range(15):
        m = pupil.learn([taught(bandit_segment(pupil, rng), label)])
        free.learn([bandit_segment(free, rng)])
    assert m["teacher_distance"] < 0.3 * first["teacher_distance"]
    assert m["teacher_weight"] == 5.0
    with torch.no_grad():
        head, free_head = pupil.actor(probe), free.actor(probe)
    assert head[..., 0].mean().item() == pytest.approx(-0.8, abs=0.2)
    assert head[..., 1].mean().item() == pytest.approx(1.0, abs=0.2)
    assert torch.sigmoid(head[..., 2]).mean().item() < 0.2
    assert free_head[..., 0].mean().item() > 0 and torch.sigmoid(free_head[..., 2]).mean() > 0.6
    # Half the decay: half the weight; all of it: no term at all.
    pupil.env_steps = 500_000
    assert pupil.learn([taught(bandit_segment(pupil, rng), label)])["teacher_weight"] == 2.5
    pupil.env_steps = 10**6
    done = pupil.learn([taught(bandit_segment(pupil, rng), label)])
    assert done["teacher_weight"] == 0.0 and "imitation_loss" not in done


def test_a_ppo_learner_with_a_teacher_refuses_segments_without_its_actions():
    config = IPPOConfig(teacher="greedy", teacher_decay_steps=1000, **SMALL)
    learner = IPPO(config, SPEC, device="cpu")
    learner.env_steps = 999
    with pytest.raises(ValueError, match="teacher='greedy' \\(weight 0.001 at 999 .*no teacher"):
        learner.learn([bandit_segment(learner, np.random.default_rng(0))])
    # Once the weight has decayed to 0 the labels are not needed: the workers stop making
    # them, and segments with and without labels are learnt from alike.
    learner.env_steps = 1000
    rng = np.random.default_rng(1)
    plain, labelled = bandit_segment(learner, rng), bandit_segment(learner, rng)
    labelled = taught(labelled, np.array([1.0, -1.0, 0.0]))
    metrics = learner.learn([plain, labelled])
    assert metrics["teacher_weight"] == 0.0 and "imitation_loss" not in metrics
