"""Radar, transitive in-team communication and jamming on hand-built states."""

import numpy as np
import pytest

from envs import core
from envs.config import ScenarioConfig
from tests.helpers import one_battle, straight

pytestmark = pytest.mark.in_process


def test_radar_sees_only_inside_its_circle():
    cfg = ScenarioConfig(n_red=1, n_blue=2, comm_range=0.0)
    s = one_battle(cfg, [(0, 0), (0, 700), (0, -900)], [0, 180, 0])
    assert s.picture[0, 0, 1] and not s.picture[0, 0, 2]
    assert s.picture[0, 1, 0] and not s.picture[0, 2, 0]


def test_team_picture_is_transitive_over_the_comm_graph():
    # Red chain 0 - 1 - 2 spaced 600 m (comm 700 m): 0 and 2 are not neighbours but connected.
    # Only red 2 sees the blue UAV, which is far from 0.
    cfg = ScenarioConfig(n_red=3, n_blue=1)
    s = one_battle(cfg, [(-1200, 0), (-600, 0), (0, 0), (500, 0)], [90, 90, 90, -90])
    assert not s.adjacency[0, 0, 2] and s.adjacency[0, 0, 1] and s.adjacency[0, 1, 2]
    assert s.reach[0, 0, 2]
    assert s.picture[0, 0, 3] and s.picture[0, 1, 3] and s.picture[0, 2, 3]
    # Break the chain: red 0 alone no longer gets the contact.
    s2 = one_battle(cfg, [(-1400, 0), (-600, 0), (0, 0), (500, 0)], [90, 90, 90, -90])
    assert not s2.reach[0, 0, 2] and not s2.picture[0, 0, 3] and s2.picture[0, 1, 3]


def test_adjacency_is_symmetric_same_team_and_exposed_in_infos():
    from envs.uav_swarm import parallel_env

    e = parallel_env()
    _, infos = e.reset(seed=1)
    adj = infos["red_0"]["adjacency"]
    assert adj.shape == (10, 10) and adj.dtype == bool
    np.testing.assert_array_equal(adj, adj.T)
    assert not adj[:5, 5:].any() and not np.diag(adj).any()


def test_jammer_corrupts_range_only_inside_jam_range():
    cfg = ScenarioConfig(n_red=1, n_blue=2, jam_range=400.0)
    # Blue 1 is 300 m from the red jammer, blue 2 is 600 m away.
    s = one_battle(cfg, [(0, 0), (300, 0), (-600, 0)], [90, -90, 90])
    a = straight(cfg, s)
    a[0, 0, 2] = 1.0  # red jams
    s1, _ = core.step(s, a, cfg)
    true = np.linalg.norm(s1.pos[0, :, None] - s1.pos[0, None, :], axis=-1)
    assert s1.jammed[0].tolist() == [False, True, False]
    assert s1.range_meas[0, 1, 0] != pytest.approx(true[1, 0])
    rel_err = abs(s1.range_meas[0, 1, 0] / true[1, 0] - 1.0)
    assert rel_err <= cfg.jam_range_error + 1e-12
    np.testing.assert_allclose(s1.range_meas[0, 2], true[2])
    np.testing.assert_allclose(s1.range_meas[0, 0], true[0])  # the jammer itself measures truly


def test_allied_jammer_does_not_jam_own_team():
    cfg = ScenarioConfig(n_red=2, n_blue=1)
    s = one_battle(cfg, [(0, 0), (100, 0), (2000, 0)], [90, 90, -90])
    a = straight(cfg, s)
    a[0, 0, 2] = 1.0
    s1, _ = core.step(s, a, cfg)
    assert not s1.jammed[0].any()


def test_active_jammer_is_detected_beyond_radar_range():
    cfg = ScenarioConfig(n_red=1, n_blue=1, radar_range=800, jam_detect_range=1200, comm_range=0.0)
    s = one_battle(cfg, [(0, 0), (1000, 0)], [0, 0])
    assert not s.picture[0, 1, 0]
    a = straight(cfg, s)
    a[0, 0, 2] = 1.0
    s1, _ = core.step(s, a, cfg)
    assert s1.picture[0, 1, 0] and not s1.picture[0, 0, 1]


def test_jammed_observation_shows_the_corrupted_range():
    cfg = ScenarioConfig(n_red=1, n_blue=1)
    s = one_battle(cfg, [(0, 0), (300, 0)], [90, -90])
    a = straight(cfg, s)
    a[0, 0, 2] = 1.0
    s1, res = core.step(s, a, cfg)
    from envs.observations import ALLY_FEATURES, ENEMY_FEATURES, OWN_FEATURES

    k = cfg.max_team
    start = len(OWN_FEATURES) + (k - 1) * len(ALLY_FEATURES)
    blue_sees = res.obs[0, 1, start : start + len(ENEMY_FEATURES)]
    diag = cfg.arena_size * np.sqrt(2)
    assert blue_sees[0] == 1.0
    assert blue_sees[3] * diag == pytest.approx(s1.range_meas[0, 1, 0], rel=1e-5)
