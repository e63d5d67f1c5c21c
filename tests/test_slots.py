"""The set-encoder networks (``network="slots"``): one size for every team size, slot order
and padding that change nothing, statistics over filled slots only."""

import numpy as np
import pytest
import torch

from agents import checkpoint
from agents.evaluate import LearnerPolicy, evaluate
from agents.export import export_onnx
from agents.ppo_config import IPPOConfig, MAPPOConfig
from agents.run_config import FrozenTeam
from agents.slots import ObsLayout
from agents.teams import load_frozen, make_learner, team_spec
from envs import core
from envs.config import ScenarioConfig, mixed_5v5
from envs.observations import features
from envs.scripted import make_policy
from services.jobs.policies import checkpoint_policy

pytestmark = pytest.mark.in_process

SIZES = [
    ScenarioConfig(),
    ScenarioConfig(n_red=20, n_blue=20),
    ScenarioConfig(n_red=64, n_blue=64, obs_k=8),
    ScenarioConfig(n_red=3, n_blue=7),
]


def learner(cfg: ScenarioConfig, config=None, seed: int = 0):
    config = config or MAPPOConfig(network="slots", hidden=(32, 32), slot_width=16)
    return make_learner(config, team_spec(cfg, "red"), seed=seed)


def shapes(module: torch.nn.Module) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in module.state_dict().items()}


@pytest.mark.parametrize(
    "config",
    [
        MAPPOConfig(network="slots", value_input="state", hidden=(32,), slot_width=8),
        MAPPOConfig(network="slots", value_input="team_obs", hidden=(32,), slot_width=8),
        IPPOConfig(network="slots", hidden=(32,), slot_width=8),
    ],
    ids=["mappo-state", "mappo-team_obs", "ippo"],
)
def test_the_networks_are_the_same_size_for_every_team_size(config):
    first = learner(SIZES[0], config)
    for cfg in SIZES[1:]:
        other = learner(cfg, config)
        assert shapes(other.actor) == shapes(first.actor)
        assert shapes(other.critic) == shapes(first.critic)
    # The MLP's first layer, by contrast, grows with the teams.
    mlp = {k: v for k, v in config.model_dump().items() if k != "network"}
    small = learner(SIZES[0], type(config)(**mlp))
    big = learner(SIZES[1], type(config)(**mlp))
    assert shapes(small.actor) != shapes(big.actor)


def test_a_team_trained_at_5v5_acts_at_20v20_and_64v64_with_the_same_weights():
    small = learner(SIZES[0], seed=1)
    for cfg in SIZES[1:3]:
        big = learner(cfg, seed=2)
        big.actor.load_state_dict(small.actor.state_dict())
        big.critic.load_state_dict(small.critic.state_dict())
        s = core.reset(cfg, np.random.default_rng(0), 3)
        obs = core.observations(s, cfg)[:, : cfg.n_red]
        step = big.explore(obs, core.global_states(s, cfg), np.random.default_rng(0))
        assert step.actions.shape == (3, cfg.n_red, 3) and np.isfinite(step.value).all()


@pytest.mark.parametrize("network", ["slots", "mlp"])
@pytest.mark.parametrize("value_input", ["state", "team_obs", "own_obs"])  # own_obs: IPPO
def test_values_pooled_once_per_battle_are_the_values_of_the_concatenated_inputs(
    network, value_input
):
    """Acting pools the global state's rows once per battle (``ValueNet.team_values``); the
    update reads each UAV's concatenated [state, observation]: the two must agree."""
    from agents.ppo import value_inputs

    cfg = ScenarioConfig()
    args = dict(network=network, hidden=(32,), slot_width=8)
    if value_input == "own_obs":
        config = IPPOConfig(**args)
    else:
        config = MAPPOConfig(**args, value_input=value_input)
    team = learner(cfg, config, seed=4)
    s = core.reset(cfg, np.random.default_rng(1), 6)
    for _ in range(20):  # a state where the UAVs have moved, some slots empty
        s, _ = core.step(s, np.random.default_rng(2).uniform(-1, 1, (6, 10, 3)), cfg)
    obs = torch.as_tensor(core.observations(s, cfg)[:, :5]).transpose(0, 1)
    state = torch.as_tensor(core.global_states(s, cfg))
    team.critic.update_inputs(value_inputs(obs, state, value_input))  # statistics not at 0/1
    team.critic.returns.update(torch.randn(64, 1) * 3 + 1)
    with torch.no_grad():
        split = team.critic.team_values(obs, state, value_input)
        whole = team.critic.value(value_inputs(obs, state, value_input))
    assert split.shape == (5, 6)
    torch.testing.assert_close(split, whole)


def observation_pair():
    """A 5 vs 5 battle's observations with index-order slots, all enemies seen."""
    cfg = ScenarioConfig(radar_range=3000.0, attack_range=350.0, comm_range=3000.0)
    s = core.reset(cfg, np.random.default_rng(4), 6)
    return cfg, torch.as_tensor(core.observations(s, cfg)[:, :5]).transpose(0, 1)


def test_the_order_of_the_slots_changes_nothing():
    cfg, obs = observation_pair()
    net = learner(cfg, seed=3).actor
    layout = ObsLayout.of(team_spec(cfg, "red"))
    own, allies, enemies = layout.split(obs)
    assert (enemies[..., 0] > 0).all()  # every slot filled: a permutation moves real UAVs
    swapped = torch.cat(
        [own, allies.flip(-2).flatten(-2), enemies[..., [3, 0, 4, 1, 2], :].flatten(-2)], dim=-1
    )
    assert not torch.equal(swapped, obs)
    torch.testing.assert_close(net(swapped), net(obs))
    # An MLP reads the slots as different inputs.
    mlp = learner(cfg, MAPPOConfig(hidden=(32, 32)), seed=3).actor
    assert not torch.allclose(mlp(swapped), mlp(obs))


def test_padding_slots_change_nothing():
    # 5 vs 5 observations padded with empty slots to the 5 vs 7 layout (K = 7).
    cfg, obs = observation_pair()
    small = learner(cfg, seed=5).actor
    wide_cfg = ScenarioConfig(n_red=5, n_blue=7)
    wide = learner(wide_cfg, seed=6).actor
    wide.load_state_dict(small.state_dict())
    own, allies, enemies = ObsLayout.of(team_spec(cfg, "red")).split(obs)
    pad = lambda x, k: torch.cat([x, x.new_zeros(*x.shape[:-2], k, x.shape[-1])], -2)  # noqa: E731
    padded = torch.cat([own, pad(allies, 2).flatten(-2), pad(enemies, 2).flatten(-2)], dim=-1)
    assert padded.shape[-1] == core.tables(wide_cfg).obs_dim
    torch.testing.assert_close(wide(padded), small(obs))


def test_slot_statistics_come_from_filled_slots_only():
    cfg = ScenarioConfig(n_red=2, n_blue=4)
    net = learner(cfg, seed=0).actor
    layout = ObsLayout.of(team_spec(cfg, "red"))
    obs = torch.zeros(8, layout.dim)
    own, ally, enemy = (len(f) for f in features(0))
    obs[:, :own] = 0.5
    first_enemy = own + layout.n_ally * ally
    obs[:, first_enemy] = 1.0  # one enemy slot filled, with range feature 0.3
    obs[:, first_enemy + 3] = 0.3
    net.update_inputs(obs)
    enemies = net.body.encoder.enemies.norm
    assert enemies.count.item() == 8  # eight filled slots, not 8 x 4
    assert enemies.mean[3].item() == pytest.approx(0.3)
    assert net.body.encoder.own_norm.mean[0].item() == pytest.approx(0.5)


def test_types_and_onnx(tmp_path):
    cfg = mixed_5v5()
    lrn = learner(cfg)
    layout = ObsLayout.of(team_spec(cfg, "red"))
    assert (layout.own, layout.ally, layout.enemy) == (13, 10, 12)
    path = export_onnx(lrn, tmp_path / "slots.onnx")
    assert path.stat().st_size > 0


def saved_team(tmp_path, cfg: ScenarioConfig, config=None, seed: int = 7):
    """A checkpoint holding a red team trained (here: statistics and weights moved off their
    initial values) at ``cfg``'s sizes."""
    lrn = learner(cfg, config, seed=seed)
    s = core.reset(cfg, np.random.default_rng(seed), 16)
    obs = torch.as_tensor(core.observations(s, cfg)[:, : cfg.n_red])
    lrn.actor.update_inputs(obs)
    path = checkpoint.save({"teams": {"red": lrn.state_dict()}}, tmp_path / "ckpt-00000001.pt")
    return lrn, path


BIG = ScenarioConfig(n_red=20, n_blue=20, obs_k=8, slot_order="nearest")


def test_a_5v5_checkpoint_flies_a_20v20_team(tmp_path):
    small = ScenarioConfig(slot_order="nearest")
    trained, path = saved_team(tmp_path, small)
    flown = load_frozen(FrozenTeam(checkpoint=str(path)), team_spec(BIG, "red"))
    assert flown.spec.n_agents == 20 and flown.spec.obs_dim == core.tables(BIG).obs_dim
    for name, module in trained.modules().items():
        for key, value in module.state_dict().items():
            assert torch.equal(flown.modules()[name].state_dict()[key], value), (name, key)
    # The weights act: both sides of 20 vs 20 battles (as blue through the mirror).
    result = evaluate(LearnerPolicy(flown), make_policy("random"), BIG, episodes=2, seeds=(0,))
    assert result.total.episodes == 4 and result.as_blue is not None
    # The control plane's evaluation path loads it the same way.
    assert isinstance(checkpoint_policy(path, "red", BIG), LearnerPolicy)


def test_a_team_sized_by_its_network_or_read_differently_is_refused(tmp_path):
    small = ScenarioConfig(slot_order="nearest")
    _, mlp = saved_team(tmp_path / "mlp", small, MAPPOConfig(hidden=(32, 32)))
    with pytest.raises(ValueError, match="5-UAV team.*only a team trained with network='slots'"):
        load_frozen(FrozenTeam(checkpoint=str(mlp)), team_spec(BIG, "red"))
    _, slots = saved_team(tmp_path / "slots", ScenarioConfig())  # index-order slots
    with pytest.raises(ValueError, match="slot_order='index'"):
        load_frozen(FrozenTeam(checkpoint=str(slots)), team_spec(BIG, "red"))
    lrn = learner(small, MAPPOConfig(hidden=(32, 32)))
    with pytest.raises(ValueError, match="depend on the team sizes"):
        lrn.load_weights(lrn.state_dict())
