"""MADDPG and MASAC updates: what moves, what must not, and what is refused."""

import math
import warnings

import numpy as np
import pytest
import torch

from agents.batch import TeamSpec, critic_input, switch_jammer, team_batch, with_own_actions
from agents.config import MADDPGConfig, MASACConfig
from agents.learner import TrainingDiverged
from agents.losses import imitation_loss, masked_mean
from agents.maddpg import MADDPG
from agents.masac import MASAC

pytestmark = pytest.mark.in_process

A, OBS, S = 6, 12, 20
SPEC = TeamSpec("red", 0, 3, 3, OBS, S)
SMALL = dict(hidden=(16, 16), batch_size=32)


def sample(n: int = 32, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    f = np.float32
    return {
        "obs": rng.uniform(-1, 1, (n, A, OBS)).astype(f),
        "actions": rng.uniform(-1, 1, (n, A, 3)).astype(f),
        "rewards": rng.normal(size=(n, A)).astype(f),
        "next_obs": rng.uniform(-1, 1, (n, A, OBS)).astype(f),
        "next_actions": rng.uniform(-1, 1, (n, A, 3)).astype(f),
        "done": rng.random((n, A)) < 0.1,
        "active": rng.random((n, A)) < 0.9,
        "state": rng.uniform(-1, 1, (n, S)).astype(f),
        "next_state": rng.uniform(-1, 1, (n, S)).astype(f),
    }


def params(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


LEARNERS = [
    pytest.param(MADDPG, MADDPGConfig, id="maddpg"),
    pytest.param(MASAC, MASACConfig, id="masac"),
]
MODES = ["team", "team_obs_opponent_obs", "all", "state"]


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("shared", [False, True])
def test_update_runs_for_every_critic_input(cls, cfg_cls, mode, shared):
    learner = cls(cfg_cls(critic_input=mode, share_parameters=shared, **SMALL), SPEC, device="cpu")
    metrics = learner.update(sample())
    assert np.isfinite(metrics["critic_loss"]) and np.isfinite(metrics["actor_loss"])
    actions = learner.act(sample()["obs"][:, :3], True, np.random.default_rng(0))
    assert actions.shape == (32, 3, 3) and np.all(np.abs(actions) <= 1)


def test_own_action_replacement_touches_only_the_agents_own_slot():
    taken = torch.zeros(2, 3, 3)
    policy = torch.ones(3, 2, 3)
    joint = with_own_actions(taken, policy)
    assert joint.shape == (3, 2, 3, 3)
    for i in range(3):
        assert joint[i, :, i].eq(1).all()
        others = [j for j in range(3) if j != i]
        assert joint[i, :, others].eq(0).all()
    ctx = torch.zeros(2, 5)
    assert critic_input(ctx, joint).shape == (3, 2, 5 + 9)
    assert critic_input(ctx, taken).shape == (2, 5 + 9)


def test_maddpg_actor_step_leaves_critic_alone_and_critic_step_leaves_actor_alone():
    learner = MADDPG(MADDPGConfig(**SMALL), SPEC, device="cpu")
    batch = sample()
    from agents.batch import team_batch

    b = team_batch(batch, SPEC, "all", torch.device("cpu"))
    critic_before, actor_before = params(learner.critic), params(learner.actor)
    # A critic-only step (what _update does first) must not move the actor.
    q = learner.critic(critic_input(b.context, b.actions)).squeeze(-1)
    learner._step((q**2).sum(), learner.critic_opt, learner.critic, "critic")
    assert same(actor_before, params(learner.actor))
    assert not same(critic_before, params(learner.critic))
    # The actor step must not move the critic.
    critic_mid = params(learner.critic)
    mu = torch.tanh(learner.actor(b.obs))
    with learner._frozen(learner.critic):
        q_pi = learner.critic(critic_input(b.context, with_own_actions(b.actions, mu)))
    learner._step(-q_pi.mean(), learner.actor_opt, learner.actor, "actor")
    assert same(critic_mid, params(learner.critic))
    assert not same(actor_before, params(learner.actor))


def test_targets_move_by_tau_only_on_their_cadence():
    cfg = MADDPGConfig(tau=0.5, target_update_interval=2, **SMALL)
    learner = MADDPG(cfg, SPEC, device="cpu")
    t0 = params(learner.critic_target)
    learner.update(sample())
    assert same(t0, params(learner.critic_target))
    learner.update(sample(seed=1))
    expected = [0.5 * a + 0.5 * b for a, b in zip(t0, params(learner.critic), strict=True)]
    for e, p in zip(expected, params(learner.critic_target), strict=True):
        torch.testing.assert_close(p, e)


def test_masac_temperature_is_per_agent_and_logged():
    learner = MASAC(MASACConfig(**SMALL), SPEC, device="cpu")
    assert learner.log_alpha.shape == (3, 1)
    assert learner.target_entropy == -3.0
    before = learner.log_alpha.detach().clone()
    m = learner.update(sample())
    assert "alpha" in m and not torch.equal(before, learner.log_alpha.detach())


def test_exploration_noise_decays_linearly():
    learner = MADDPG(
        MADDPGConfig(noise_std_start=0.4, noise_std_end=0.1, noise_decay_steps=100, **SMALL),
        SPEC,
        device="cpu",
    )
    assert learner.noise_std() == pytest.approx(0.4)
    learner.observe_env_steps(50)
    assert learner.noise_std() == pytest.approx(0.25)
    learner.observe_env_steps(500)
    assert learner.noise_std() == pytest.approx(0.1)


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
def test_nan_loss_stops_with_a_reason_and_changes_nothing(cls, cfg_cls):
    learner = cls(cfg_cls(**SMALL), SPEC, device="cpu")
    bad = sample()
    bad["rewards"][:, :3] = np.nan
    before = params(learner.critic if cls is MADDPG else learner.critic1)
    with pytest.raises(TrainingDiverged, match="critic loss is nan"):
        learner.update(bad)
    assert same(before, params(learner.critic if cls is MADDPG else learner.critic1))


def test_nan_actions_of_down_uavs_are_ignored():
    learner = MADDPG(MADDPGConfig(**SMALL), SPEC, device="cpu")
    s = sample()
    s["actions"][~s["active"]] = np.nan
    s["next_actions"][~s["active"] | s["done"]] = np.nan
    assert np.isfinite(learner.update(s)["critic_loss"])


def test_state_dict_round_trip_and_refusals():
    a = MASAC(MASACConfig(**SMALL), SPEC, device="cpu")
    a.update(sample())
    b = MASAC(MASACConfig(**SMALL), SPEC, seed=9, device="cpu")
    b.load_state_dict(a.state_dict())
    assert same(params(a.actor), params(b.actor)) and b.updates == 1
    torch.testing.assert_close(a.log_alpha, b.log_alpha)
    maddpg = MADDPG(MADDPGConfig(**SMALL), SPEC, device="cpu")
    with pytest.raises(ValueError, match="algorithm 'masac'"):
        maddpg.load_state_dict(a.state_dict())
    other = MASAC(MASACConfig(**SMALL), TeamSpec("red", 0, 4, 2, OBS, S), device="cpu")
    with pytest.raises(ValueError, match="made for team"):
        other.load_state_dict(a.state_dict())
    wider = MASAC(MASACConfig(hidden=(32, 32), batch_size=32), SPEC, device="cpu")
    with pytest.raises(ValueError, match="hidden"):
        wider.load_state_dict(a.state_dict())


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"gamma": 1.5}, "gamma must be between 0 and 1"),
        ({"tau": 0.0}, "tau must be > 0 and <= 1"),
        ({"batch_size": 0}, "batch_size must be between 1 and 1000000"),
        ({"hidden": (0, 8)}, "hidden widths must be between 1 and 8192"),
        ({"critic_input": "everything"}, "critic_input"),
        ({"actor_lr": -1}, "actor_lr must be > 0"),
    ],
)
def test_out_of_range_hyperparameters_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        MADDPGConfig(**kw)


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
def test_bfloat16_precision_runs_the_update_matmuls_in_bfloat16_and_keeps_float32_state(
    cls, cfg_cls, monkeypatch
):
    import agents.learner as learner_module

    monkeypatch.setattr(learner_module, "native_bfloat16", lambda device: True)  # no warning
    runs = {}
    for precision in ("float32", "bfloat16"):
        learner = cls(cfg_cls(precision=precision, **SMALL), SPEC, seed=3, device="cpu")
        seen: list[torch.dtype] = []
        critic = learner.critic if cls is MADDPG else learner.critic1
        hook = critic.register_forward_hook(lambda m, i, out, seen=seen: seen.append(out.dtype))
        before = params(learner.actor) + params(critic)
        metrics = learner.update(sample())
        hook.remove()
        assert not same(before, params(learner.actor) + params(critic))  # both steps ran
        state = [*learner.actor.parameters(), *critic.parameters()]
        assert all(p.dtype == torch.float32 for p in state)
        assert all(
            v.dtype == torch.float32
            for s in learner.actor_opt.state.values()
            for v in s.values()
            if torch.is_tensor(v) and v.dim() > 0
        )
        assert learner.last_td_errors is not None and learner.last_td_errors.dtype == np.float32
        # Acting, for rollouts and evaluation, stays float32 whatever the update precision.
        assert (
            learner.act(sample()["obs"][:, :3], False, np.random.default_rng(0)).dtype == np.float32
        )
        runs[precision] = (seen, metrics)
    assert set(runs["float32"][0]) == {torch.float32}
    assert set(runs["bfloat16"][0]) == {torch.bfloat16}
    # The same update from the same weights, rounded differently: close, not equal.
    fp32, bf16 = runs["float32"][1]["critic_loss"], runs["bfloat16"][1]["critic_loss"]
    assert fp32 != bf16 and bf16 == pytest.approx(fp32, rel=0.02)


def test_bfloat16_without_native_support_warns_and_says_why(monkeypatch):
    import agents.learner as learner_module

    monkeypatch.setattr(learner_module, "native_bfloat16", lambda device: False)
    with pytest.warns(RuntimeWarning, match="without native bfloat16"):
        learner = MADDPG(MADDPGConfig(precision="bfloat16", **SMALL), SPEC, device="cpu")
    assert learner.precision_note is not None and "several times slower" in learner.precision_note
    assert MADDPG(MADDPGConfig(**SMALL), SPEC, device="cpu").precision_note is None
    with pytest.raises(ValueError, match="precision"):
        MADDPGConfig(precision="float16")


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
@pytest.mark.parametrize("shared", [False, True])
def test_split_critic_input_is_the_same_update_up_to_rounding(cls, cfg_cls, shared):
    runs = []
    for split in (False, True):
        cfg = cfg_cls(
            critic_input="all", share_parameters=shared, split_critic_input=split, **SMALL
        )
        learner = cls(cfg, SPEC, seed=5, device="cpu")
        metrics = [learner.update(sample(seed=k)) for k in range(3)]
        runs.append((metrics, params(learner.actor)))
    (m0, actor0), (m1, actor1) = runs
    for a, b in zip(m0, m1, strict=True):
        assert b["actor_loss"] == pytest.approx(a["actor_loss"], rel=1e-4, abs=1e-6)
        assert b["actor_grad_norm"] == pytest.approx(a["actor_grad_norm"], rel=1e-4, abs=1e-6)
    for p, q in zip(actor0, actor1, strict=True):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5)


def test_switch_jammer_is_the_switch_forward_and_the_identity_backward():
    raw = torch.tensor([[0.3, -0.2, 0.7], [0.1, 0.5, -0.01], [0.0, 0.0, 0.0]], requires_grad=True)
    out = switch_jammer(raw)
    assert out[:, 2].tolist() == [1.0, -1.0, -1.0]  # 0 is off, as in the simulator (> 0: on)
    assert torch.equal(out[:, :2], raw[:, :2])
    weights = torch.arange(9.0).reshape(3, 3)
    (out * weights).sum().backward()
    assert torch.equal(raw.grad, weights)  # straight through: each output's own gradient


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
def test_with_jammer_switch_critics_see_only_the_switch_and_the_actor_still_learns_it(cls, cfg_cls):
    n, m = SPEC.n_agents, SPEC.n_opponents
    own_obs, opp_obs = n * OBS, m * OBS
    # Jammer columns of the critic input: the opponents' actions, then the team's own.
    jam_cols = [own_obs + opp_obs + 3 * k + 2 for k in range(m)]
    jam_cols += [own_obs + opp_obs + 3 * m + 3 * k + 2 for k in range(n)]
    for switch in (False, True):
        learner = cls(cfg_cls(critic_input="all", jammer_switch=switch, **SMALL), SPEC, seed=2)
        seen: list[torch.Tensor] = []
        critics = [learner.critic] if cls is MADDPG else [learner.critic1, learner.critic2]
        targets = (
            [learner.critic_target]
            if cls is MADDPG
            else [learner.critic1_target, learner.critic2_target]
        )
        for c in critics + targets:
            c.register_forward_pre_hook(lambda _m, args, seen=seen: seen.append(args[0].detach()))
        learner.update(sample())
        jam = torch.cat([x[..., jam_cols].flatten() for x in seen])
        assert len(seen) == 2 * len(critics) + len(targets)  # critic step, actor step, target
        values = set(jam.unique().tolist())
        if switch:
            assert values <= {-1.0, 0.0, 1.0}  # 0: a down UAV's zeroed action
        else:
            assert len(values) > 3  # raw actions
        last = [p for name, p in learner.actor.named_parameters() if name.endswith("bias")][-1]
        assert last.grad is not None and (last.grad[..., 2] != 0).all()


def with_teacher(s: dict[str, np.ndarray], seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {**s, "teacher": rng.uniform(-1, 1, s["actions"].shape).astype(np.float32)}


def critics_of(learner) -> list[torch.nn.Module]:
    return [learner.critic] if isinstance(learner, MADDPG) else [learner.critic1, learner.critic2]


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
def test_the_teacher_term_pulls_the_actors_to_the_teachers_actions(cls, cfg_cls):
    batch = with_teacher(sample())
    own = batch["active"][:, : SPEC.n_agents]

    def distance(learner) -> float:
        acts = learner.act(batch["obs"][:, : SPEC.n_agents], False, np.random.default_rng(0))
        sq = ((acts - batch["teacher"][:, : SPEC.n_agents]) ** 2).sum(-1)
        return float(sq[own].mean())

    kw = dict(actor_lr=1e-2, **SMALL)
    taught = cls(cfg_cls(teacher="greedy", teacher_weight=10, teacher_filter=False, **kw), SPEC)
    plain = cls(cfg_cls(**kw), SPEC)
    before = distance(taught)
    assert before == pytest.approx(distance(plain))  # same seed, same start
    for _ in range(60):
        metrics = taught.update(batch)
        plain.update(batch)
    assert metrics["teacher_weight"] == 10 and "teacher_kept" not in metrics  # no filter
    assert distance(taught) < 0.5 * min(before, distance(plain))


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
def test_the_q_filter_imitates_only_where_the_critics_prefer_the_teacher(cls, cfg_cls):
    learner = cls(cfg_cls(teacher="greedy", **SMALL), SPEC, seed=2)
    b = team_batch(with_teacher(sample()), SPEC, "all", learner.device)
    critics = critics_of(learner)
    with torch.no_grad():  # the smaller critic's value of the teacher's actions
        q_teacher = torch.stack([learner._policy_q(c, b, b.teacher) for c in critics]).amin(0)
    signs = np.random.default_rng(3).choice([-1.0, 1.0], size=tuple(q_teacher.shape))
    delta = torch.as_tensor(signs, dtype=q_teacher.dtype)
    actions = torch.zeros_like(b.teacher)
    _, metrics = learner._imitation(b, actions, q_teacher + delta, critics)
    n = SPEC.n_agents
    assert metrics["teacher_kept"] == pytest.approx(masked_mean((delta < 0).float(), b.mask) / n)
    nothing, _ = learner._imitation(b, actions, q_teacher + 1.0, critics)  # the actor is better
    assert nothing.item() == 0.0
    everything, _ = learner._imitation(b, actions, q_teacher - 1.0, critics)
    assert everything.item() == pytest.approx(imitation_loss(actions, b.teacher, b.mask)[0].item())


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
def test_unlabelled_transitions_are_left_out_of_the_teacher_term(cls, cfg_cls):
    """Transitions a worker played past the decay's end carry NaN labels
    (``BattleRunner.teacher_actions``): the term is the one over the labelled ones alone."""
    learner = cls(cfg_cls(teacher="greedy", teacher_filter=False, **SMALL), SPEC, seed=2)
    s = with_teacher(sample())
    b = team_batch(s, SPEC, "all", learner.device)
    half = np.zeros(s["teacher"].shape[0], dtype=bool)
    half[::2] = True
    blanked = {**s, "teacher": np.where(half[:, None, None], np.nan, s["teacher"])}
    kept = {**s, "active": s["active"] & ~half[:, None]}
    actions = torch.zeros_like(b.teacher)
    critics = critics_of(learner)
    q = torch.zeros_like(b.mask)

    def term(arrays: dict[str, np.ndarray]) -> tuple[torch.Tensor, dict[str, float]]:
        loss, metrics = learner._imitation(
            team_batch(arrays, SPEC, "all", learner.device), actions, q, critics
        )
        assert loss is not None
        return loss, metrics

    loss, metrics = term(blanked)
    expected, _ = term(kept)
    assert torch.isfinite(loss) and loss.item() == pytest.approx(expected.item())
    assert loss.item() != pytest.approx(term(s)[0].item())  # not the term over all of them
    assert math.isfinite(metrics["teacher_distance"])


def test_the_teacher_weight_decays_with_environment_steps_and_then_is_skipped():
    learner = MADDPG(
        MADDPGConfig(teacher="tactical", teacher_weight=2.0, teacher_decay_steps=1000, **SMALL),
        SPEC,
    )
    seen = []
    for steps in (0, 500, 500, 1000):
        learner.observe_env_steps(steps)
        seen.append(learner.teacher_weight())
    assert seen == pytest.approx([2.0, 1.0, 0.0, 0.0])
    metrics = learner.update(with_teacher(sample()))
    assert metrics["teacher_weight"] == 0.0 and "imitation_loss" not in metrics
    assert MADDPG(MADDPGConfig(**SMALL), SPEC).teacher_weight() == 0.0


def test_a_learner_with_a_teacher_refuses_samples_without_its_actions():
    learner = MASAC(MASACConfig(teacher="greedy", **SMALL), SPEC)
    with pytest.raises(ValueError, match="teacher='greedy'.*no teacher actions"):
        learner.update(sample())


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"teacher": "tactician"}, "teacher"),
        ({"teacher_weight": -1.0}, "teacher_weight"),
        ({"teacher_dims": ("turn", "roll")}, "teacher_dims"),
        ({"teacher_dims": ("turn", "turn")}, "teacher_dims"),
        ({"teacher_dims": ()}, "teacher_dims"),
    ],
)
def test_a_bad_teacher_is_refused_with_the_field_named(kw, field):
    with pytest.raises(ValueError, match=field):
        MADDPGConfig(**kw)


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
def test_only_the_teacher_dims_are_imitated_and_filtered_with_the_actors_own_rest(cls, cfg_cls):
    learner = cls(cfg_cls(teacher="greedy", teacher_dims=("turn", "thrust"), **SMALL), SPEC)
    b = team_batch(with_teacher(sample()), SPEC, "all", learner.device)
    actions = torch.zeros_like(b.teacher, requires_grad=True)
    critics = critics_of(learner)
    with torch.no_grad():  # the teacher's turn and thrust with the actor's own jammer (0)
        mixed = torch.cat([b.teacher[..., :2], torch.zeros_like(b.teacher[..., 2:])], dim=-1)
        q_mixed = torch.stack([learner._policy_q(c, b, mixed) for c in critics]).amin(0)
    loss, metrics = learner._imitation(b, actions, q_mixed - 1e-3, critics)
    assert metrics["teacher_kept"] == pytest.approx(1.0)  # the mixed action is a little better
    expected = imitation_loss(actions[..., :2], b.teacher[..., :2], b.mask)[0]
    assert loss.item() == pytest.approx(expected.item())
    loss.backward()
    assert (actions.grad[..., 2] == 0).all() and (actions.grad[..., :2] != 0).any()


@pytest.mark.parametrize(("cls", "cfg_cls"), LEARNERS)
def test_a_filtered_teacher_on_some_dims_runs_in_a_bfloat16_update(cls, cfg_cls):
    cfg = cfg_cls(precision="bfloat16", teacher="greedy", teacher_dims=("turn",), **SMALL)
    with warnings.catch_warnings():  # CPUs without native bfloat16 warn that it is slow
        warnings.simplefilter("ignore", RuntimeWarning)
        learner = cls(cfg, SPEC)
    metrics = learner.update(with_teacher(sample()))
    assert 0.0 <= metrics["teacher_kept"] <= 1.0 and math.isfinite(metrics["imitation_loss"])
