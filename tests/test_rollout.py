"""The rollout loop's bookkeeping across episode ends (agents.rollout.BattleRunner)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.rollout import BattleRunner
from agents.run_config import ScriptedTeam
from agents.teams import build_controller
from envs import core
from envs.config import ScenarioConfig

pytestmark = pytest.mark.in_process


def test_global_states_follow_the_battles_that_reset_and_keep_the_final_ones() -> None:
    # Short battles of uneven length (wiped out or run to the limit): some steps end a few
    # battles, others none.
    cfg = ScenarioConfig(n_red=3, n_blue=3, max_steps=100)
    teams = {
        "red": build_controller(ScriptedTeam(name="tactical"), cfg, "red", seed=0),
        "blue": build_controller(ScriptedTeam(name="greedy"), cfg, "blue", seed=1),
    }
    runner = BattleRunner(
        cfg,
        teams,
        24,
        reset_rng=np.random.default_rng(2),
        act_rng=np.random.default_rng(3),
    )
    partial_ends = 0
    for _ in range(110):
        before = runner.state
        runner.step(explore=False)
        assert runner.pending is not None
        reset = runner.state.episode != before.episode
        # The next step starts from the fresh battles' states and the others' as they are.
        np.testing.assert_array_equal(runner.gstate, core.global_states(runner.state, cfg))
        # The transition keeps each ended battle's final state, not its fresh one.
        ended, _ = core.step(before, runner.pending["actions"], cfg, autoreset=False)
        np.testing.assert_array_equal(runner.pending["next_state"], core.global_states(ended, cfg))
        partial_ends += bool(0 < reset.sum() < runner.n_battles)
    assert partial_ends >= 3  # the case that matters: some battles reset while others fly on
