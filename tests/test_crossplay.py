"""Cross-play tables, the meta-game solver and ratings (agents.crossplay, agents.metagame)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.crossplay import PairResult, PayoffTable, play_pair
from agents.metagame import population_game, rate, solve_zero_sum
from envs.config import ScenarioConfig
from envs.scripted import make_policy

pytestmark = pytest.mark.in_process

SMALL = ScenarioConfig(n_red=2, n_blue=2, max_steps=60)


def test_rock_paper_scissors_equilibrium_is_uniform_with_value_zero():
    rps = np.array([[0, -1, 1], [1, 0, -1], [-1, 1, 0]], dtype=float)
    x, y, v = solve_zero_sum(rps)
    np.testing.assert_allclose(x, [1 / 3] * 3, atol=1e-9)
    np.testing.assert_allclose(y, [1 / 3] * 3, atol=1e-9)
    assert abs(v) < 1e-9


def test_a_dominated_strategy_gets_no_weight():
    # Row 0 beats row 1 against every column; column 1 is dominated for the column player.
    game = np.array([[0.2, 0.6], [-0.4, 0.1]])
    x, y, v = solve_zero_sum(game)
    np.testing.assert_allclose(x, [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(y, [1.0, 0.0], atol=1e-9)
    assert v == pytest.approx(0.2)
    # Matching pennies with unequal stakes: the known mixed equilibrium (3/7, 4/7), value 1/7.
    x, y, v = solve_zero_sum(np.array([[3.0, -1.0], [-2.0, 1.0]]))
    np.testing.assert_allclose(x, [3 / 7, 4 / 7], atol=1e-9)
    np.testing.assert_allclose(y, [2 / 7, 5 / 7], atol=1e-9)
    assert v == pytest.approx(1 / 7)


def test_solver_refuses_unplayed_entries():
    with pytest.raises(ValueError, match="unplayed"):
        solve_zero_sum(np.array([[0.0, np.nan], [0.1, 0.0]]))


@pytest.fixture(scope="module")
def ladder_table():
    names = ["random", "greedy", "tactical"]
    policies = [make_policy(n) for n in names]
    pairs = {
        (i, j): play_pair(policies[i], policies[j], SMALL, episodes=40, seeds=(0, 1))
        for i in range(3)
        for j in range(i + 1, 3)
    }
    return PayoffTable.from_pairs(names, pairs)


def test_pairs_mirror_across_side_swaps_and_repeat_for_fixed_seeds():
    a, b = make_policy("greedy"), make_policy("random")
    ab = play_pair(a, b, SMALL, episodes=30, seeds=(3,))
    ba = play_pair(b, a, SMALL, episodes=30, seeds=(3,))
    # B against A plays the very same battles, seen from the other side.
    assert ba == ab.mirrored()
    assert ab.episodes == 60
    assert play_pair(a, b, SMALL, episodes=30, seeds=(3,)) == ab  # reproducible
    assert play_pair(a, b, SMALL, episodes=30, seeds=(4,)) != ab


def test_table_is_antisymmetric_and_serialisable(ladder_table):
    m = ladder_table.payoff_matrix()
    np.testing.assert_allclose(m, -m.T)
    assert np.all(np.diag(m) == 0)
    d = ladder_table.reward_diffs()
    np.testing.assert_allclose(d[~np.isnan(d)], -d.T[~np.isnan(d)])
    out = ladder_table.as_dict()
    assert out["names"] == ["random", "greedy", "tactical"]
    assert out["results"][0][0] is None
    cell = out["results"][1][0]
    lo, hi = cell["win_rate_ci95"]
    assert lo <= cell["win_rate"] <= hi and cell["episodes"] == 160


def test_ratings_and_equilibrium_order_the_scripted_ladder(ladder_table):
    ratings = rate(ladder_table)
    assert [r.name for r in ratings] == ["tactical", "greedy", "random"]
    eq = population_game(ladder_table)
    assert eq.row_mixture[2] > 0.99  # tactical is the equilibrium of the ladder
    assert eq.value == pytest.approx(0.0, abs=1e-9)  # symmetric game: value 0
    weak = population_game(ladder_table, ["random"], ["greedy", "tactical"])
    assert weak.value < 0


def test_pair_result_interval_and_mirror_arithmetic():
    r = PairResult(wins=3, draws=1, losses=0, reward_diff_sum=8.0, reward_diff_sq=20.0)
    assert r.reward_diff == 2.0
    lo, hi = r.reward_diff_ci95()  # variance (20 - 4*4) / 3 = 4/3
    assert hi - lo == pytest.approx(2 * 1.96 * np.sqrt(4 / 3 / 4))
    m = r.mirrored()
    assert (m.wins, m.losses, m.reward_diff) == (0, 3, -2.0)
    with pytest.raises(ValueError, match="0 <= i < j"):
        PayoffTable.from_pairs(["a", "b"], {(1, 0): r})


def test_a_pair_task_process_builds_each_policy_once_until_its_file_changes(tmp_path):
    import os

    import services.jobs.crossplay as cp
    from agents.config import MADDPGConfig
    from agents.run_config import MADDPGTeam, RunConfig, ScriptedTeam
    from agents.trainer import LocalTrainer
    from services.jobs.crossplay import NamedPolicy, cached_policy, pair_task

    run = RunConfig(
        scenario=SMALL,
        red=MADDPGTeam(config=MADDPGConfig(hidden=(16, 16))),
        blue=ScriptedTeam(name="greedy"),
        episodes=2,
        n_battles=2,
        checkpoint_every=0,
    )
    path = str(LocalTrainer(run, tmp_path).save_checkpoint())
    learned = NamedPolicy.model_validate(
        {"name": "net", "policy": {"kind": "checkpoint", "run_id": "r", "team": "red"}}
    ).model_dump_json()
    greedy = NamedPolicy.model_validate(
        {"name": "greedy", "policy": {"kind": "scripted", "name": "greedy"}}
    ).model_dump_json()
    sj = SMALL.model_dump_json()
    cp._policies.clear()
    first = cached_policy(learned, path, sj)
    assert cached_policy(learned, path, sj) is first  # built once
    longer = SMALL.model_copy(update={"max_steps": 61}).model_dump_json()
    assert cached_policy(learned, path, longer) is not first  # another scenario
    # The same pair from a cached and from a freshly built policy: the same counts.
    warm = pair_task(learned, path, greedy, None, sj, 4, [0])
    cp._policies.clear()
    assert pair_task(learned, path, greedy, None, sj, 4, [0]) == warm
    # A rewritten checkpoint is read again; the cache stays bounded.
    before = cached_policy(learned, path, sj)
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    after = cached_policy(learned, path, sj)
    assert after is not before and cached_policy(learned, path, sj) is after
    for k in range(cp.POLICY_CACHE_SIZE + 5):
        cached_policy(greedy.replace('"greedy"', f'"greedy{k}"', 1), None, sj)
    assert len(cp._policies) == cp.POLICY_CACHE_SIZE
