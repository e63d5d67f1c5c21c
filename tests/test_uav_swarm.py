"""The PettingZoo adapter: API conformance, equality with the batched core, dead agents."""

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test

from envs import core
from envs.config import ScenarioConfig
from envs.uav_swarm import env, parallel_env

pytestmark = pytest.mark.in_process

SIZES = [pytest.param({}, id="5v5"), pytest.param({"n_red": 3, "n_blue": 7}, id="3v7")]


@pytest.mark.parametrize("kw", SIZES)
def test_parallel_api(kw):
    parallel_api_test(parallel_env(**kw), num_cycles=300)


@pytest.mark.parametrize("kw", SIZES)
def test_parallel_seed(kw):
    parallel_seed_test(lambda: parallel_env(**kw))


@pytest.mark.parametrize("kw", SIZES)
def test_aec_api(kw):
    api_test(env(**kw), num_cycles=200)


@pytest.mark.parametrize("kw", SIZES)
def test_render_modes(kw):
    render_test(lambda render_mode=None: env(render_mode=render_mode, **kw))


def test_spaces_sample_what_gymnasiums_box_draws():
    """Our spaces' fast ``sample`` is ``Box.sample``: the same numbers from the same seed."""
    e = parallel_env()
    for space in (e.action_space("red_0"), e.observation_space("blue_4"), e.state_space):
        ref = spaces.Box(-1.0, 1.0, space.shape, np.float32)
        assert isinstance(space, spaces.Box) and space == ref
        space.seed(7)
        ref.seed(7)
        for _ in range(50):
            got, want = space.sample(), ref.sample()
            assert got.dtype == np.float32 and space.contains(got)
            np.testing.assert_array_equal(got, want)
        with pytest.raises(gymnasium.error.Error, match="mask"):
            space.sample(mask=np.ones(space.shape, bool))


def test_rgb_frame_shows_both_teams():
    e = parallel_env(render_mode="rgb_array")
    e.reset(seed=0)
    frame = e.render()
    assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8
    red = (frame[..., 0] > 180) & (frame[..., 1] < 100)
    blue = (frame[..., 2] > 180) & (frame[..., 0] < 100)
    assert red.sum() > 20 and blue.sum() > 20
    # Red spawns on the west (left) side, blue on the east.
    assert np.argwhere(red)[:, 1].mean() < np.argwhere(blue)[:, 1].mean()


def test_adapter_equals_the_batched_core_step_for_step():
    cfg = ScenarioConfig()
    e = parallel_env()
    obs, _ = e.reset(seed=123)
    s = core.reset(cfg, np.random.default_rng(123), 1)
    np.testing.assert_array_equal(core.observations(s, cfg)[0, 0], obs["red_0"])
    rng = np.random.default_rng(0)
    names = e.possible_agents
    while e.agents:
        a = rng.uniform(-1, 1, (1, len(names), 3))
        live = set(e.agents)
        obs, rew, term, trunc, infos = e.step(
            {n: a[0, i] for i, n in enumerate(names) if n in live}
        )
        s, res = core.step(s, a, cfg, autoreset=False)
        for i, n in enumerate(names):
            if n in live:
                np.testing.assert_array_equal(obs[n], res.obs[0, i])
                assert rew[n] == pytest.approx(float(res.reward[0, i]))
                assert term[n] == bool(res.terminated[0, i])
                assert trunc[n] == bool(res.truncated[0, i])
            else:
                assert n not in obs
        np.testing.assert_array_equal(e.state(), core.global_states(s, cfg)[0])


def test_dead_agents_leave_and_final_infos_carry_the_outcome():
    e = parallel_env(n_red=2, n_blue=1)
    half = e.config.arena_size / 2
    e.reset(seed=0)
    # Put red_0 at the edge, flying out: it dies on the first step, the others fly on.
    st = e.battle_state
    pos = st.pos.copy()
    pos[0, 0] = (-half + 1.0, 0.0)
    heading = st.heading.copy()
    heading[0, 0] = -np.pi / 2
    e._state = core.build_state(e.config, pos, heading)
    zero = np.zeros(3)
    _, rew, term, _, infos = e.step({a: zero for a in e.agents})
    assert term["red_0"] and infos["red_0"]["death_cause"] == "boundary"
    assert rew["red_0"] <= -e.config.rewards.death
    assert "red_0" not in e.agents and set(e.agents) == {"red_1", "blue_0"}
    with pytest.raises(ValueError, match="missing actions"):
        e.step({"red_1": zero})
    while e.agents:
        _, _, _, _, infos = e.step({a: zero for a in e.agents})
    outcomes = {a: i["outcome"] for a, i in infos.items()}
    assert set(outcomes.values()) <= {"win", "loss", "draw"}
    assert infos["red_1"]["reward_terms"].keys() >= {"kill", "death", "outcome", "advantage"}


def test_bad_actions_name_the_agent():
    e = parallel_env()
    e.reset(seed=0)
    acts = {a: np.zeros(3) for a in e.agents}
    with pytest.raises(ValueError, match="red_2 must have shape"):
        e.step({**acts, "red_2": np.zeros(4)})
    with pytest.raises(ValueError, match="unknown agent 'green_0'"):
        e.step({**acts, "green_0": np.zeros(3)})
    with pytest.raises(ValueError, match="blue_3 in battle 0 is not finite"):
        e.step({**acts, "blue_3": np.array([0.0, np.nan, 0.0])})


def test_bad_config_and_render_mode_are_refused():
    with pytest.raises(ValueError, match="n_red must be between 1 and 64"):
        parallel_env(n_red=0)
    with pytest.raises(ValueError, match="render_mode must be one of"):
        parallel_env(render_mode="ascii")
