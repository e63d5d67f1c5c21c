"""Pinned episodes: a silent change of any battle rule changes these numbers.

The other core tests compare the code with itself (same seed, same trajectory); these pin
what fixed-seed battles between scripted rungs produce, from spawn to the end: who won, when,
the kills and shots, how each UAV went down, red's summed return and red 0's final position.
A deliberate rule change updates them in the same commit and says why.
"""

import numpy as np
import pytest

from envs import core
from envs.config import ScenarioConfig
from envs.policy import joint_actions
from envs.scripted import make_policy
from envs.state import BOUNDARY, COLLISION, MISSILE

pytestmark = pytest.mark.in_process


def play_out(cfg: ScenarioConfig, red: str, blue: str, seed: int, n_battles: int) -> dict:
    rng = np.random.default_rng(seed)
    s = core.reset(cfg, rng, n_battles)
    red_policy, blue_policy = make_policy(red), make_policy(blue)
    ret = np.zeros((n_battles, cfg.n_agents))
    fired = np.zeros(n_battles, dtype=int)
    length = np.zeros(n_battles, dtype=int)
    result = np.zeros(n_battles, dtype=int)
    live = np.ones(n_battles, dtype=bool)
    while live.any():
        a = joint_actions(s, cfg, red_policy, blue_policy, rng)
        s, res = core.step(s, a, cfg, autoreset=False)
        ret += res.reward * live[:, None]
        fired += (res.fired & live[:, None]).sum(axis=1)
        end = res.done & live
        length[end], result[end] = res.length[end], res.outcome[end, 0]
        live &= ~res.done
    cause = s.death_cause
    return {
        "result": result.tolist(),
        "length": length.tolist(),
        "kills": s.kills.sum(axis=1).tolist(),
        "fired": fired.tolist(),
        "missile": (cause == MISSILE).sum(axis=1).tolist(),
        "collision": (cause == COLLISION).sum(axis=1).tolist(),
        "boundary": (cause == BOUNDARY).sum(axis=1).tolist(),
        "red_return": ret[:, : cfg.n_red].sum(axis=1),
        "blue_return": ret[:, cfg.n_red :].sum(axis=1),
        "red0_pos": s.pos[:, 0],
    }


def check(got: dict, want: dict) -> None:
    for key in ("result", "length", "kills", "fired", "missile", "collision", "boundary"):
        assert got[key] == want[key], key
    np.testing.assert_allclose(got["red_return"], want["red_return"], atol=2e-3)
    np.testing.assert_allclose(got["blue_return"], want["blue_return"], atol=2e-3)
    np.testing.assert_allclose(got["red0_pos"], want["red0_pos"], atol=2e-3)


def test_default_rules_greedy_against_tactical():
    got = play_out(ScenarioConfig(), "greedy", "tactical", seed=2026, n_battles=6)
    check(
        got,
        {
            "result": [-1, -1, -1, 0, -1, -1],
            "length": [100] * 6,
            "kills": [4, 6, 4, 4, 5, 5],
            "fired": [18, 17, 19, 15, 16, 16],
            "missile": [4, 6, 4, 4, 5, 5],
            "collision": [0, 0, 0, 0, 0, 2],
            "boundary": [0] * 6,
            "red_return": [-50.129, -33.374, -50.104, -17.626, -35.722, -70.071],
            "blue_return": [104.325, 90.4, 154.494, 21.359, 69.307, 89.464],
            "red0_pos": [
                [-72.173, -44.864],
                [-73.963, -182.883],
                [-138.214, 275.013],
                [518.351, 48.424],
                [333.217, -187.51],
                [-387.455, 455.344],
            ],
        },
    )


def test_heading_autopilot_tactical_against_random():
    cfg = ScenarioConfig(action_mode="heading", slot_order="nearest")
    got = play_out(cfg, "tactical", "random", seed=7, n_battles=4)
    check(
        got,
        {
            "result": [1, 1, 1, 1],
            "length": [100, 100, 78, 100],
            "kills": [1, 3, 4, 1],
            "fired": [10, 6, 11, 6],
            "missile": [1, 3, 4, 1],
            "collision": [2, 0, 0, 0],
            "boundary": [0, 0, 1, 3],
            "red_return": [134.583, 163.419, 156.867, 125.45],
            # Each crash of blue's random UAVs costs the loss at once (issue 19 bug 4): 2 in
            # battle 0 and 3 in battle 3 mid-battle; battle 2's crash is its last step.
            "blue_return": [-108.085, -71.966, -89.325, -120.642],
            "red0_pos": [
                [-188.161, -988.149],
                [554.681, 52.441],
                [52.817, 77.192],
                [616.807, 165.512],
            ],
        },
    )
