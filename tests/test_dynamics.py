"""Coordinated-turn kinematics (paper eq. 2-3): sign convention, limits, speed law."""

import math

import numpy as np
import pytest

from envs import core
from envs.config import ScenarioConfig
from tests.helpers import one_battle, straight

pytestmark = pytest.mark.in_process

# A wide arena and far-apart teams so nothing but kinematics happens.
CFG = ScenarioConfig(
    n_red=1,
    n_blue=1,
    arena_size=40_000,
    radar_range=500,
    attack_range=300,
    jam_detect_range=500,
    max_steps=1000,
)


def lone_pair(heading_deg: float = 0.0, **kw) -> core.BattleState:
    return one_battle(CFG, [(0.0, 0.0), (15_000.0, 15_000.0)], [heading_deg, 0.0], **kw)


def test_positive_roll_command_turns_right_clockwise():
    s = lone_pair(0.0)
    a = straight(CFG, s)
    a[0, 0, 0] = 1.0
    for _ in range(5):
        s, _ = core.step(s, a, CFG)
    assert s.roll[0, 0] > 0
    assert s.heading[0, 0] > 0  # from north toward east
    assert s.pos[0, 0, 0] > 0  # drifted east


def test_negative_roll_turns_left():
    s = lone_pair(0.0)
    a = straight(CFG, s)
    a[0, 0, 0] = -1.0
    for _ in range(5):
        s, _ = core.step(s, a, CFG)
    assert s.heading[0, 0] < 0 and s.pos[0, 0, 0] < 0


def test_roll_never_leaves_the_limit_and_rate_is_bounded():
    s = lone_pair(0.0)
    rng = np.random.default_rng(0)
    limit = math.radians(CFG.max_roll)
    max_change = math.radians(CFG.max_roll_rate) * CFG.dt
    for _ in range(200):
        a = straight(CFG, s)
        a[0, :, 0] = rng.choice([-5.0, 5.0, 1.0, -1.0], size=2)  # out-of-range commands clip
        prev = s.roll.copy()
        s, _ = core.step(s, a, CFG)
        assert np.all(np.abs(s.roll) <= limit + 1e-12)
        assert np.all(np.abs(s.roll - prev) <= max_change + 1e-12)
        assert np.all(s.heading > -math.pi) and np.all(s.heading <= math.pi)


def test_heading_rate_is_g_tan_roll_over_v():
    roll = math.radians(20)
    s = lone_pair(0.0, roll=[roll, 0.0])
    a = straight(CFG, s, thrust=0.0)
    s2, _ = core.step(s, a, CFG)
    v = s2.speed[0, 0]
    assert s2.heading[0, 0] == pytest.approx(CFG.gravity * math.tan(roll) / v * CFG.dt)


def test_full_turn_wraps_heading():
    s = lone_pair(170.0, roll=[math.radians(30), 0.0])
    a = straight(CFG, s)
    for _ in range(10):
        s, _ = core.step(s, a, CFG)
    assert -math.pi < s.heading[0, 0] < 0  # crossed the 180 degree seam


def test_speed_follows_force_minus_drag_within_limits():
    s = lone_pair(0.0)
    v0 = s.speed[0, 0]
    a = straight(CFG, s, thrust=1.0)
    s1, _ = core.step(s, a, CFG)
    expected = v0 + (CFG.max_thrust / CFG.mass - CFG.drag_coef * v0**2) * CFG.dt
    assert s1.speed[0, 0] == pytest.approx(expected)
    # Full thrust settles where thrust equals drag, sqrt(F / (m k)), unless v_max caps it:
    # with k = 0.006 that is 31.6 m/s; with k = 0.002, 54.8 m/s, held at v_max = 40.
    for drag, settled in ((0.006, math.sqrt(60.0 / (10.0 * 0.006))), (0.002, CFG.v_max)):
        cfg = CFG.model_copy(update={"drag_coef": drag})
        s1 = s
        for _ in range(300):
            s1, _ = core.step(s1, a, cfg)
        assert s1.speed[0, 0] == pytest.approx(settled, rel=1e-6)
    s2 = s
    idle = straight(CFG, s, thrust=-1.0)
    for _ in range(300):
        s2, _ = core.step(s2, idle, CFG)
    assert s2.speed[0, 0] == pytest.approx(CFG.v_min)


def test_position_advances_along_the_heading():
    s = lone_pair(90.0)  # east
    s1, _ = core.step(s, straight(CFG, s), CFG)
    d = s1.pos[0, 0] - s.pos[0, 0]
    assert d[0] == pytest.approx(s1.speed[0, 0] * CFG.dt)
    assert d[1] == pytest.approx(0.0, abs=1e-9)


def test_dead_uavs_do_not_move():
    dead = lone_pair(0.0, alive=[True, False])
    s1, _ = core.step(dead, straight(CFG, dead, thrust=1.0), CFG, autoreset=False)
    np.testing.assert_array_equal(s1.pos[0, 1], dead.pos[0, 1])
