"""Attack and defend angles (paper eq. 5, read with the product of norms) on hand-built pairs."""

import math

import numpy as np
import pytest

from envs.geometry import attack_angle, defend_angle, pairwise, unit_heading, wrap_angle
from envs.uav_swarm import attack_angle as public_attack_angle
from envs.uav_swarm import defend_angle as public_defend_angle

pytestmark = pytest.mark.in_process


def vel(heading_deg: float, speed: float = 30.0) -> np.ndarray:
    return speed * unit_heading(np.radians(heading_deg))


def test_public_names_are_exported_from_uav_swarm():
    assert public_attack_angle is attack_angle
    assert public_defend_angle is defend_angle


def test_tail_chase_is_ideal_for_the_attacker():
    # i 300 m south of j, both flying north: i points at j and sits on j's tail.
    pi, pj = np.array([0.0, -300.0]), np.array([0.0, 0.0])
    assert attack_angle(pi, vel(0), pj) == pytest.approx(0.0, abs=1e-9)
    assert defend_angle(pi, pj, vel(0)) == pytest.approx(0.0, abs=1e-9)
    # Seen from j, i is dead astern: j's attack angle on i is 180 degrees.
    assert attack_angle(pj, vel(0), pi) == pytest.approx(math.pi)


def test_head_on_pass_both_noses_on_neither_on_a_tail():
    pi, pj = np.array([0.0, 0.0]), np.array([0.0, 500.0])
    vi, vj = vel(0), vel(180)
    assert attack_angle(pi, vi, pj) == pytest.approx(0.0, abs=1e-9)
    assert attack_angle(pj, vj, pi) == pytest.approx(0.0, abs=1e-9)
    assert defend_angle(pi, pj, vj) == pytest.approx(math.pi)
    assert defend_angle(pj, pi, vi) == pytest.approx(math.pi)


def test_beam_crossing_is_ninety_degrees():
    # j crosses i's nose from left to right, 400 m ahead.
    pi, pj = np.array([0.0, 0.0]), np.array([0.0, 400.0])
    assert attack_angle(pi, vel(0), pj) == pytest.approx(0.0, abs=1e-9)
    assert defend_angle(pi, pj, vel(90)) == pytest.approx(math.pi / 2)
    # i flying east with j straight north of it: j is on i's beam.
    assert attack_angle(pi, vel(90), pj) == pytest.approx(math.pi / 2)


def test_angles_are_continuous_across_the_180_degree_seam():
    pi, pj = np.array([0.0, 0.0]), np.array([0.0, -400.0])  # j due south of i
    a1 = attack_angle(pi, vel(179.9), pj)
    a2 = attack_angle(pi, vel(-179.9), pj)
    assert a1 == pytest.approx(a2)
    assert a1 == pytest.approx(math.radians(0.1), abs=1e-9)


def test_degenerate_vectors_give_finite_angles():
    p = np.array([10.0, 10.0])
    assert np.isfinite(attack_angle(p, vel(0), p))
    assert np.isfinite(defend_angle(p, p + 1.0, np.zeros(2)))


def test_angles_broadcast_over_batches():
    pi = np.zeros((4, 3, 2))
    pj = np.broadcast_to(np.array([0.0, 100.0]), (4, 3, 2))
    v = np.broadcast_to(vel(0), (4, 3, 2))
    assert attack_angle(pi, v, pj).shape == (4, 3)


def test_wrap_angle_range_is_half_open_at_minus_pi():
    a = np.array([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, 2 * math.pi + 0.1])
    w = wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(w, [math.pi, math.pi, math.pi, math.pi, 0.0, 0.1], atol=1e-12)


def test_pairwise_matches_public_functions():
    rng = np.random.default_rng(3)
    pos = rng.uniform(-1000, 1000, (2, 6, 2))
    heading = rng.uniform(-math.pi, math.pi, (2, 6))
    pw = pairwise(pos, heading)
    u = unit_heading(heading)
    for b in range(2):
        for i in range(6):
            for j in range(6):
                if i == j:
                    continue
                ac = attack_angle(pos[b, i], u[b, i], pos[b, j])
                de = defend_angle(pos[b, i], pos[b, j], u[b, j])
                assert math.acos(pw.cos_ac[b, i, j]) == pytest.approx(ac, abs=1e-7)
                assert math.acos(pw.cos_de[b, i, j]) == pytest.approx(de, abs=1e-7)
                assert pw.dist[b, i, j] == pytest.approx(np.linalg.norm(pos[b, j] - pos[b, i]))
