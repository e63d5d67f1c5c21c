"""Head-to-head evaluation: tallies, intervals, side swaps, and the mirrored view."""

import numpy as np
import pytest

from agents.batch import TeamSpec
from agents.behaviour import behaviour
from agents.config import MADDPGConfig
from agents.evaluate import LearnerPolicy, evaluate, wilson
from agents.maddpg import MADDPG
from agents.teams import team_spec
from envs import core
from envs.config import ScenarioConfig
from envs.observations import ACTION_MIRROR, mirror_signs
from envs.scripted import make_policy

pytestmark = pytest.mark.in_process

CFG = ScenarioConfig(n_red=3, n_blue=3, max_steps=60)


def test_wilson_interval_known_values():
    lo, hi = wilson(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0


def test_evaluate_counts_both_sides_and_orders_the_ladder():
    result = evaluate(make_policy("greedy"), make_policy("random"), CFG, episodes=60, seeds=(0, 1))
    total = result.total
    assert total.episodes == 2 * 2 * 60
    assert result.as_red.episodes == result.as_blue.episodes == 120
    assert total.wins > 3 * total.losses
    lo, hi = total.interval()
    assert lo <= total.win_rate <= hi
    again = evaluate(make_policy("greedy"), make_policy("random"), CFG, episodes=60, seeds=(0, 1))
    assert again.as_dict() == result.as_dict()


def test_both_sides_needs_equal_teams_and_episodes_must_be_positive():
    uneven = ScenarioConfig(n_red=2, n_blue=3)
    with pytest.raises(ValueError, match="both_sides needs equal teams"):
        evaluate(make_policy("random"), make_policy("random"), uneven, episodes=2)
    with pytest.raises(ValueError, match="episodes must be at least 1"):
        evaluate(make_policy("random"), make_policy("random"), CFG, episodes=0)


def test_a_learner_playing_its_other_side_sees_the_battle_mirrored():
    learner = MADDPG(MADDPGConfig(hidden=(16, 16)), team_spec(CFG, "red"), device="cpu")
    state = core.reset(CFG, np.random.default_rng(0), 4)
    rng = np.random.default_rng(1)
    obs = core.observations(state, CFG)
    own_side = LearnerPolicy(learner)(state, CFG, "red", rng)
    np.testing.assert_allclose(own_side, learner.act(obs[:, :3], False, rng))
    other_side = LearnerPolicy(learner)(state, CFG, "blue", rng)
    expected = learner.act(obs[:, 3:] * mirror_signs(3), False, rng) * ACTION_MIRROR
    np.testing.assert_allclose(other_side, expected)
    plain = LearnerPolicy(learner, mirror=False)(state, CFG, "blue", rng)
    np.testing.assert_allclose(plain, learner.act(obs[:, 3:], False, rng))


def test_learner_policy_refuses_a_team_of_another_size():
    learner = MADDPG(MADDPGConfig(hidden=(8,)), TeamSpec("red", 0, 2, 3, 10, 20), device="cpu")
    state = core.reset(CFG, np.random.default_rng(0), 1)
    with pytest.raises(ValueError, match="controls 2 UAVs; the red team has 3"):
        LearnerPolicy(learner)(state, CFG, "red", np.random.default_rng(0))


def test_behaviour_counts_shots_deaths_and_jammer_use_consistently():
    cfg = ScenarioConfig(n_red=3, n_blue=3)
    report = behaviour(make_policy("tactical"), make_policy("greedy"), cfg, battles=40, seed=5)
    red, blue = report["red"], report["blue"]
    assert report["red_wins"] + report["draws"] + report["red_losses"] == 40
    # Greedy never jams and flies at full thrust; tactical jams, more with an enemy in its
    # attack zone (which has its own nose on it, greedy being a pure pursuer) than without.
    assert blue["jam"] == 0.0 and blue["thrust"] == 1.0
    assert red["jam_in_zone"] > red["jam_out_of_zone"] > 0.0 and red["zone_steps"] > 0
    # Every missile death is some shooter's hit (two hits on one UAV in a step: one death).
    for shooter, target in ((red, blue), (blue, red)):
        hits = round(shooter["hit_rate"] * shooter["fired"])
        assert 0 <= hits - target["deaths"]["missile"] <= max(2, hits // 20)
        assert target["deaths"]["missile"] > 0
    assert sum(red["deaths"].values()) <= 40 * 3
    with pytest.raises(ValueError, match="battles"):
        behaviour(make_policy("greedy"), make_policy("greedy"), cfg, battles=0)
