"""Scripted opponents: the ladder's order, the policy contract and the steering helpers.

The ladder battles run on the batched core with fixed seeds, so every number here is
reproducible; each matchup is played with both side assignments on the same spawns so that
any red/blue asymmetry of the arena cancels.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
import pytest

from envs import core
from envs.config import ScenarioConfig
from envs.geometry import pairwise
from envs.scripted import (
    LADDER,
    ScriptedPolicy,
    act_in_groups,
    joint_actions,
    make_policy,
    roll_rate_command,
)
from envs.state import BOUNDARY, BattleState

pytestmark = pytest.mark.in_process

CFG = ScenarioConfig()  # 5 vs 5, the default scenario
N_BATTLES = 200  # per side assignment
SEED = 2024


class Battles(NamedTuple):
    outcome: np.ndarray  # (B,) +1 / 0 / -1 for the red team
    death_cause: np.ndarray  # (B, A) at the end of each battle


def play(
    red: ScriptedPolicy,
    blue: ScriptedPolicy,
    cfg: ScenarioConfig = CFG,
    n_battles: int = N_BATTLES,
    seed: int = SEED,
) -> Battles:
    """One episode in each of ``n_battles`` battles (the core resets finished ones in place;
    only the first episode of each slot is recorded)."""
    rng = np.random.default_rng(seed)
    state = core.reset(cfg, rng, n_battles)
    outcome = np.zeros(n_battles, dtype=np.int8)
    cause = np.zeros((n_battles, cfg.n_agents), dtype=np.int8)
    running = np.ones(n_battles, dtype=bool)
    while running.any():
        state, res = core.step(state, joint_actions(state, cfg, red, blue, rng), cfg)
        new = res.done & running
        if new.any():
            outcome[new] = res.outcome[new, 0]
            cause[new] = res.ended.death_cause[new]
        running &= ~res.done
    return Battles(outcome, cause)


class Matchup(NamedTuple):
    win: float
    draw: float
    loss: float
    as_red: Battles  # the first policy playing red
    as_blue: Battles  # ... playing blue, on the same spawns


def matchup(a: str, b: str, strength_b: float = 1.0) -> Matchup:
    """Win/draw/loss rates of ``a`` against ``b`` over both side assignments."""
    pa, pb = make_policy(a), make_policy(b, strength_b)
    as_red, as_blue = play(pa, pb), play(pb, pa)
    result = np.concatenate([as_red.outcome, -as_blue.outcome])
    return Matchup(
        float(np.mean(result == 1)),
        float(np.mean(result == 0)),
        float(np.mean(result == -1)),
        as_red,
        as_blue,
    )


@pytest.fixture(scope="module")
def ladder() -> dict[tuple[str, str], Matchup]:
    pairs = [("greedy", "random"), ("tactical", "greedy"), ("tactical", "random")]
    return {pair: matchup(*pair) for pair in pairs}


# --- the ladder is ordered --------------------------------------------------------------


def test_ladder_names() -> None:
    assert LADDER == ("random", "greedy", "tactical")


def test_greedy_beats_random_by_a_wide_margin(ladder) -> None:
    m = ladder[("greedy", "random")]
    assert m.win >= 0.8, m[:3]
    for battles, sign in ((m.as_red, 1), (m.as_blue, -1)):
        assert np.mean(battles.outcome * sign == 1) >= 0.75  # on either side


def test_tactical_beats_greedy(ladder) -> None:
    m = ladder[("tactical", "greedy")]
    assert m.win >= 0.6, m[:3]
    assert m.win - m.loss >= 0.4, m[:3]
    for battles, sign in ((m.as_red, 1), (m.as_blue, -1)):
        assert np.mean(battles.outcome * sign == 1) > 2 * np.mean(battles.outcome * sign == -1)


def test_tactical_beats_random(ladder) -> None:
    m = ladder[("tactical", "random")]
    assert m.win >= 0.85, m[:3]


def test_scripted_rungs_keep_off_the_boundary(ladder) -> None:
    red = np.arange(CFG.n_agents) < CFG.n_red
    for (a, _), m in ladder.items():
        own_red = m.as_red.death_cause[:, red]
        own_blue = m.as_blue.death_cause[:, ~red]
        assert not (own_red == BOUNDARY).any(), a
        assert not (own_blue == BOUNDARY).any(), a


def test_strength_zero_plays_like_random(ladder) -> None:
    # Greedy fares against tactical at strength 0 as it does against random play.
    against_random = ladder[("greedy", "random")]
    against_zero = matchup("greedy", "tactical", strength_b=0.0)
    assert abs(against_zero.win - against_random.win) < 0.06
    assert abs(against_zero.loss - against_random.loss) < 0.04


# --- the policy contract ----------------------------------------------------------------


def _random_states(cfg: ScenarioConfig, n_battles: int, steps: int, seed: int) -> BattleState:
    """States a few random steps into a battle, so that they are not all fresh spawns."""
    rng = np.random.default_rng(seed)
    state = core.reset(cfg, rng, n_battles)
    policy = make_policy("random")
    for _ in range(steps):
        state, _ = core.step(state, joint_actions(state, cfg, policy, policy, rng), cfg)
    return state


@pytest.mark.parametrize("name", LADDER)
@pytest.mark.parametrize("strength", [0.0, 0.5, 1.0])
def test_actions_have_team_shape_and_range(name: str, strength: float) -> None:
    cfg = ScenarioConfig(n_red=2, n_blue=3)
    state = _random_states(cfg, n_battles=16, steps=30, seed=1)
    policy = make_policy(name, strength)
    rng = np.random.default_rng(0)
    for team, n in (("red", 2), ("blue", 3)):
        act = policy(state, cfg, team, rng)
        assert act.shape == (16, n, 3)
        assert np.isfinite(act).all()
        assert (np.abs(act) <= 1.0).all()
    both = joint_actions(state, cfg, policy, policy, rng)
    assert both.shape == (16, 5, 3)


def test_joint_actions_put_red_first() -> None:
    state = _random_states(CFG, n_battles=8, steps=40, seed=2)
    red, blue = make_policy("tactical"), make_policy("greedy")
    both = joint_actions(state, CFG, red, blue, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    np.testing.assert_array_equal(both[:, : CFG.n_red], red(state, CFG, "red", rng))
    np.testing.assert_array_equal(both[:, CFG.n_red :], blue(state, CFG, "blue", rng))


def test_deterministic_for_a_fixed_seed() -> None:
    def actions(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        state = core.reset(CFG, rng, 32)
        red, blue = make_policy("tactical", 0.7), make_policy("greedy", 0.4)
        out = []
        for _ in range(60):
            act = joint_actions(state, CFG, red, blue, rng)
            state, _ = core.step(state, act, CFG)
            out.append(act)
        return np.stack(out)

    np.testing.assert_array_equal(actions(5), actions(5))
    assert not np.array_equal(actions(5), actions(6))


@pytest.mark.parametrize("team", ["red", "blue"])
def test_rungs_in_groups_act_as_each_rung_alone_on_its_battles(team: str) -> None:
    # A league's anchors in one step: one team view for all their battles, each rung on its
    # own (interleaved, unsorted) battles, the random stream drawn in the same order.
    state = _random_states(CFG, n_battles=90, steps=30, seed=11)
    order = np.random.default_rng(12).permutation(90)
    groups = [order[:25], order[25:40], order[40:70], order[70:]]
    policies = [
        make_policy("tactical"),
        make_policy("random"),
        make_policy("greedy", 0.6),
        make_policy("tactical", 0.8),
    ]
    got = act_in_groups(policies, groups, state, CFG, team, np.random.default_rng(13))
    rng = np.random.default_rng(13)
    for policy, group, act in zip(policies, groups, got, strict=True):
        np.testing.assert_array_equal(act, policy(state.take(group), CFG, team, rng))
    with pytest.raises(ValueError, match=r"team must be one of \('red', 'blue'\)"):
        act_in_groups(policies, groups, state, CFG, "green", rng)


def test_bad_name_is_rejected_with_the_choices() -> None:
    with pytest.raises(ValueError, match=r"name must be one of .*'random', 'greedy', 'tactical'"):
        make_policy("expert")


@pytest.mark.parametrize("strength", [-0.1, 1.5, math.nan])
def test_bad_strength_is_rejected_with_the_range(strength: float) -> None:
    with pytest.raises(ValueError, match="strength must be between 0 and 1"):
        make_policy("greedy", strength)


def test_bad_team_is_rejected() -> None:
    state = core.reset(CFG, np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match=r"team must be one of \('red', 'blue'\)"):
        make_policy("greedy")(state, CFG, "green", np.random.default_rng(0))


def test_strength_zero_acts_uniformly() -> None:
    state = _random_states(CFG, n_battles=400, steps=40, seed=4)
    act = make_policy("tactical", 0.0)(state, CFG, "red", np.random.default_rng(7))
    x = act.reshape(-1, 3)
    n = len(x)
    assert abs(x.mean(axis=0)).max() < 4.0 / math.sqrt(3 * n)  # 4 standard errors
    # Kolmogorov-Smirnov distance of each action component to U(-1, 1).
    for k in range(3):
        xs = np.sort(x[:, k])
        cdf = (xs + 1.0) / 2.0
        ks = np.max(np.abs(cdf - np.arange(1, n + 1) / n))
        assert ks < 1.63 / math.sqrt(n)  # the 1% critical value
    assert abs(np.mean(x[:, 2] > 0) - 0.5) < 0.05  # the jammer on about half the time


def test_strength_blends_the_rung_with_random_play() -> None:
    state = _random_states(CFG, n_battles=400, steps=10, seed=5)
    act = make_policy("greedy", 0.3)(state, CFG, "blue", np.random.default_rng(8))
    # Greedy always flies at full thrust with the jammer off; random never hits 1.0 exactly.
    follows = (act[..., 1] == 1.0) & (act[..., 2] == -1.0)
    assert abs(follows.mean() - 0.3) < 0.04


def test_greedy_flies_full_thrust_and_never_jams() -> None:
    state = _random_states(CFG, n_battles=50, steps=30, seed=6)
    act = make_policy("greedy")(state, CFG, "red", np.random.default_rng(0))
    assert (act[..., 1] == 1.0).all()
    assert (act[..., 2] <= 0.0).all()


# --- hand-built states ------------------------------------------------------------------


def hand_state(
    cfg: ScenarioConfig, pos: list[tuple[float, float]], heading_deg: list[float]
) -> BattleState:
    """One battle with UAVs at ``pos`` and headings, level, every enemy in the picture."""
    base = core.reset(cfg, np.random.default_rng(0), 1)
    p = np.asarray(pos, dtype=np.float64)[None]
    h = np.radians(np.asarray(heading_deg, dtype=np.float64))[None]
    a = cfg.n_agents
    red = np.arange(a) < cfg.n_red
    enemy = red[:, None] != red[None, :]
    return dataclasses.replace(
        base,
        pos=p,
        heading=h,
        roll=np.zeros((1, a)),
        range_meas=pairwise(p, h).dist,
        picture=enemy[None].copy(),
        reach=(~enemy)[None].copy(),
        adjacency=(~enemy & ~np.eye(a, dtype=bool))[None].copy(),
    )


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_greedy_turns_towards_an_enemy_on_its_side(side: float) -> None:
    cfg = ScenarioConfig(n_red=1, n_blue=1)
    # Red flies north; blue is ahead and off to the right (side +1) or left (side -1).
    state = hand_state(cfg, [(0.0, -500.0), (300.0 * side, -200.0)], [0.0, 0.0])
    policy = make_policy("greedy")
    act = policy(state, cfg, "red", np.random.default_rng(0))
    assert np.sign(act[0, 0, 0]) == side  # positive roll turns right
    # Flying it on, red's heading swings towards the enemy's bearing (45 degrees off).
    idle = np.zeros((1, 1, 3))
    for _ in range(6):
        act = policy(state, cfg, "red", np.random.default_rng(0))
        state, _ = core.step(state, np.concatenate([act, idle], axis=1), cfg)
    assert 0.0 < side * math.degrees(state.heading[0, 0]) < 60.0


def test_tactical_jams_head_on_and_not_on_the_tail() -> None:
    cfg = ScenarioConfig(n_red=1, n_blue=1)
    policy = make_policy("tactical")
    # Head-on at 250 m: blue's nose is on red, so red jams rather than trade shots.
    head_on = hand_state(cfg, [(0.0, 0.0), (0.0, 250.0)], [0.0, 180.0])
    assert policy(head_on, cfg, "red", np.random.default_rng(0))[0, 0, 2] > 0.0
    # On blue's tail at 250 m: a clean shot, so the jammer stays off and the lock builds.
    tail = hand_state(cfg, [(0.0, 0.0), (0.0, 250.0)], [0.0, 0.0])
    assert policy(tail, cfg, "red", np.random.default_rng(0))[0, 0, 2] < 0.0


def test_policies_ignore_enemies_outside_the_picture() -> None:
    cfg = ScenarioConfig(n_red=2, n_blue=2)
    state = hand_state(
        cfg, [(0.0, 0.0), (200.0, 0.0), (0.0, 300.0), (900.0, 900.0)], [0.0, 0.0, 180.0, 90.0]
    )
    picture = state.picture.copy()
    picture[0, :2, 3] = False  # blue_1 is unseen by red
    state = dataclasses.replace(state, picture=picture)
    pos, heading = state.pos.copy(), state.heading.copy()
    pos[0, 3], heading[0, 3] = (200.0, 900.0), -1.0  # the unseen enemy moves and turns
    moved = dataclasses.replace(state, pos=pos, heading=heading)
    for name in ("greedy", "tactical"):
        policy = make_policy(name)
        a = policy(state, cfg, "red", np.random.default_rng(0))
        b = policy(moved, cfg, "red", np.random.default_rng(0))
        np.testing.assert_array_equal(a, b)


# --- steering ---------------------------------------------------------------------------


def test_roll_rate_command_steers_and_saturates() -> None:
    cfg = CFG
    zero = np.zeros(1)
    speed = np.full(1, 25.0)
    # On course and level: hold.
    assert roll_rate_command(zero, zero, zero, speed, cfg)[0] == 0.0
    # A big error to the right: full right roll rate; to the left: full left.
    assert roll_rate_command(np.radians([90.0]), zero, zero, speed, cfg)[0] == 1.0
    assert roll_rate_command(np.radians([-90.0]), zero, zero, speed, cfg)[0] == -1.0
    # Error across the +/-180 seam: the short way round (right, from -170 to +170 is left).
    assert roll_rate_command(np.radians([170.0]), np.radians([-170.0]), zero, speed, cfg)[0] < 0
    # At the roll limit with the error gone: roll back out.
    max_roll = np.radians([cfg.max_roll])
    assert roll_rate_command(zero, zero, max_roll, speed, cfg)[0] == -1.0
    # Never asks for more than the roll limit: at full roll and a big error, hold the roll.
    assert roll_rate_command(np.radians([90.0]), zero, max_roll, speed, cfg)[0] == 0.0


def test_heading_autopilot_turns_onto_the_commanded_offset_and_holds_it() -> None:
    cfg = ScenarioConfig(n_red=1, n_blue=1, action_mode="heading")
    s = core.build_state(cfg, np.array([[[0.0, -900.0], [0.0, 900.0]]]), np.radians([[0.0, 180.0]]))
    a = np.zeros((1, 2, 3))
    a[..., 2] = -1.0
    for _ in range(5):  # offset 0: straight on
        s, _ = core.step(s, a, cfg, autoreset=False)
    assert s.heading[0, 0] == pytest.approx(0.0, abs=1e-9)
    # Command 90 deg right of the nose once, then "stay on course" (offset 0) would stop
    # the turn; so the command is re-issued as the remaining offset, as a policy would.
    for _ in range(30):
        a[0, 0, 0] = float(np.degrees(np.radians(90.0) - s.heading[0, 0])) / 180.0
        s, _ = core.step(s, a, cfg, autoreset=False)
    assert np.degrees(s.heading[0, 0]) == pytest.approx(90.0, abs=2.0)
    assert abs(s.roll[0, 0]) < np.radians(5.0)  # rolled back out, wings nearly level


def test_heading_commands_of_plus_and_minus_one_turn_opposite_ways() -> None:
    """Regression: the autopilot wrapped the offset, so -180 deg read +180 and turned right."""
    cfg = ScenarioConfig(n_red=1, n_blue=1, action_mode="heading")
    turned = {}
    for u in (-1.0, -0.99, 0.99, 1.0):
        s = core.build_state(
            cfg, np.array([[[0.0, -900.0], [0.0, 900.0]]]), np.radians([[0.0, 180.0]])
        )
        a = np.zeros((1, 2, 3))
        a[..., 2] = -1.0
        a[0, 0, 0] = u
        for _ in range(4):
            s, _ = core.step(s, a, cfg, autoreset=False)
        turned[u] = float(np.degrees(s.heading[0, 0]))
    assert turned[-1.0] < -10.0 and turned[1.0] > 10.0  # left and right
    assert turned[-1.0] == pytest.approx(-turned[1.0], abs=1e-9)
    assert turned[-1.0] == pytest.approx(turned[-0.99], abs=1.0)


def test_scripted_rungs_fly_the_same_under_either_action_mode() -> None:
    heading = CFG.model_copy(update={"action_mode": "heading"})
    for rung in ("greedy", "tactical"):
        policy = make_policy(rung)
        runs = []
        for cfg in (CFG, heading):
            rng = np.random.default_rng(3)
            s = core.reset(cfg, rng, 16)
            for _ in range(25):
                s, _ = core.step(s, joint_actions(s, cfg, policy, policy, rng), cfg)
            runs.append(s)
        np.testing.assert_allclose(runs[1].pos, runs[0].pos, atol=1e-6)
        np.testing.assert_array_equal(runs[1].alive, runs[0].alive)
