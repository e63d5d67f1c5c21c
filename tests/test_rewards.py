"""The shaping terms against hand-computed values (docs/environment.md, "Rewards").

Every UAV flies wings level due north with no thrust, so the geometry after the step is the
one built: lines of sight along the y axis give cosines of exactly +-1, abeam gives 0.
"""

import numpy as np
import pytest

from envs import core
from envs.config import RewardConfig, ScenarioConfig
from tests.helpers import one_battle, straight

pytestmark = pytest.mark.in_process

SHAPING = RewardConfig(advantage=1.0, closing=1.0)


def one_step(cfg: ScenarioConfig, xy, speed=None):
    kw = {} if speed is None else {"speed": speed}
    s = one_battle(cfg, xy, [0.0] * cfg.n_agents, **kw)
    _, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
    return res


def test_advantage_is_the_best_attack_minus_the_worst_threat():
    # Red 0 sits 200 m behind blue 0 (a perfect tail position: A = 1), while blue 1 sits 250 m
    # behind red 0 (red's worst threat: A = 1); red has blue 1 dead astern (A = 0 on it).
    cfg = ScenarioConfig(n_red=1, n_blue=2, rewards=SHAPING)
    res = one_step(cfg, [(0, -200), (0, 0), (0, -450)])
    np.testing.assert_allclose(res.terms["advantage"][0], [1 - 1, 0 - 1, 1 - 0], atol=1e-9)
    # Abeam, 200 m apart on parallel tracks: each has the other at 90 deg off the nose and off
    # its tail, A = (1 + 0)/2 * (1 + 0)/2 = 1/4 both ways, so the term is 0 for both.
    cfg = ScenarioConfig(n_red=1, n_blue=1, rewards=SHAPING)
    res = one_step(cfg, [(0, 0), (200, 0)])
    np.testing.assert_allclose(res.terms["advantage"][0], [0.0, 0.0], atol=1e-9)
    # The weight scales it; a tail chase beyond radar range (900 m > 800 m) counts nothing.
    w = ScenarioConfig(n_red=1, n_blue=1, rewards=RewardConfig(advantage=0.2, closing=0.0))
    np.testing.assert_allclose(
        one_step(w, [(0, -200), (0, 0)]).terms["advantage"][0], [0.2, -0.2], atol=1e-9
    )
    np.testing.assert_allclose(
        one_step(w, [(0, -900), (0, 0)]).terms["advantage"][0], [0.0, 0.0], atol=1e-12
    )


def test_closing_is_the_gap_closing_rate_on_the_nearest_enemy_over_twice_v_max():
    cfg = ScenarioConfig(n_red=1, n_blue=1, rewards=SHAPING)
    # Red at 35 m/s chases blue at 20 m/s; with no thrust each slows by k v^2 dt in the step.
    res = one_step(cfg, [(0, -200), (0, 0)], speed=[35.0, 20.0])
    v_red = 35.0 - cfg.drag_coef * 35.0**2 * cfg.dt  # 32.703125
    v_blue = 20.0 - cfg.drag_coef * 20.0**2 * cfg.dt  # 19.25
    rate = (v_red - v_blue) / (2 * cfg.v_max)  # 0.16816...
    assert rate == pytest.approx(0.168164, abs=1e-6)
    # The gap closes at that rate seen from either end.
    np.testing.assert_allclose(res.terms["closing"][0], [rate, rate], atol=1e-9)
    # Flying apart (blue faster) opens it: negative for both.
    res = one_step(cfg, [(0, -200), (0, 0)], speed=[20.0, 35.0])
    np.testing.assert_allclose(res.terms["closing"][0], [-rate, -rate], atol=1e-9)
    # Only the nearest enemy counts: blue 1 closes on red from behind at 40 m/s (150 m), but
    # red's nearest is blue 0 ahead at 100 m, which flies as fast as red: red's rate is 0.
    cfg2 = ScenarioConfig(n_red=1, n_blue=2, rewards=SHAPING)
    res = one_step(cfg2, [(0, -200), (0, -100), (0, -350)], speed=[25.0, 25.0, 40.0])
    v25 = 25.0 - cfg2.drag_coef * 25.0**2 * cfg2.dt
    v40 = 40.0 - cfg2.drag_coef * 40.0**2 * cfg2.dt
    assert res.terms["closing"][0, 0] == pytest.approx(0.0, abs=1e-9)
    assert res.terms["closing"][0, 2] == pytest.approx((v40 - v25) / (2 * cfg2.v_max))


def test_each_team_may_weigh_the_terms_its_own_way():
    # Red 0 tail-chases blue 0 from 150 m and shoots it down on its third step in most battles.
    blue_w = RewardConfig(kill=0.0, death=3.0, win=0.0, loss=7.0, advantage=0.5, closing=0.0)
    cfg = ScenarioConfig(n_red=1, n_blue=1, rewards=RewardConfig(closing=0.0), blue_rewards=blue_w)
    assert cfg.team_rewards("red") == cfg.rewards and cfg.team_rewards("blue") == blue_w
    s = core.BattleState.concat([one_battle(cfg, [(0, -150), (0, 0)], [0.0, 0.0])] * 64)
    s = s.put(
        np.arange(64), core.BattleState(**{**s.__dict__, "key": np.arange(1, 65, dtype=np.uint64)})
    )
    first = None
    for _ in range(cfg.lock_steps):
        s, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
        first = res if first is None else first
    np.testing.assert_allclose(first.terms["advantage"][:, 0], 0.2)  # red's weight
    np.testing.assert_allclose(first.terms["advantage"][:, 1], -0.5)  # blue's own
    hit = res.hit[:, 0]
    assert hit.any()
    np.testing.assert_allclose(res.terms["kill"][:, 0], 10.0 * hit)
    np.testing.assert_allclose(res.terms["death"][:, 1], -3.0 * hit)
    np.testing.assert_allclose(res.terms["outcome"][:, 1], -7.0 * hit)
    np.testing.assert_allclose(res.terms["outcome"][:, 0], 20.0 * hit)


def test_zero_sum_cancels_with_per_team_weights_and_must_be_chosen_for_both():
    from pydantic import ValidationError

    red_w = RewardConfig(zero_sum=True, advantage=1.0)
    blue_w = RewardConfig(zero_sum=True, kill=2.0, advantage=0.3, closing=0.4)
    cfg = ScenarioConfig(n_red=2, n_blue=3, rewards=red_w, blue_rewards=blue_w)
    s = core.reset(cfg, np.random.default_rng(4), 32)
    rng = np.random.default_rng(5)
    red = core.tables(cfg).red
    for _ in range(40):
        s, res = core.step(s, rng.uniform(-1, 1, (32, cfg.n_agents, 3)), cfg)
        r = res.reward.astype(np.float64)
        np.testing.assert_allclose(r[:, red].sum(1), -r[:, ~red].sum(1), atol=1e-3)
    with pytest.raises(ValidationError, match=r"blue_rewards.zero_sum must equal rewards.zero_sum"):
        ScenarioConfig(rewards=red_w, blue_rewards=RewardConfig())
