"""Best responses against frozen teams (agents.best_response)."""

from __future__ import annotations

import json

import pytest
import torch

from agents.best_response import best_response
from agents.config import MASACConfig
from agents.run_config import FrozenTeam, MASACTeam, RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs.config import RewardConfig, ScenarioConfig
from tests.test_learning import COMMON as LEARNING_COMMON
from tests.test_learning import SCENARIO as LEARNING_SCENARIO

# One thread and nothing started: any xdist lane may run it (tests/conftest.py).
pytestmark = pytest.mark.in_process

TINY = ScenarioConfig(n_red=2, n_blue=2, max_steps=30)
SMALL_MASAC = MASACTeam(
    config=MASACConfig(hidden=(16, 16), batch_size=64, update_every=16, warmup_steps=256)
)


# The learning tests' scenario with the 150-step limit the tests below were measured with.
SCENARIO_150 = LEARNING_SCENARIO.model_copy(update={"max_steps": 150})
# The learner settings of the learning tests as they were when the frozen-target test below
# was measured (2x64, gamma 0.95), on their scenario without the boundary term.
FROZEN_SCENARIO = SCENARIO_150.model_copy(update={"rewards": RewardConfig()})
FROZEN_COMMON = {
    **{k: v for k, v in LEARNING_COMMON.items() if k != "gamma"},
    "update_every": 16,
    "hidden": (64, 64),
}


def test_the_target_never_changes_and_the_baselines_are_fair(tmp_path):
    torch.set_num_threads(1)
    run = RunConfig(
        name="target",
        scenario=TINY,
        red=SMALL_MASAC,
        blue=ScriptedTeam(name="random"),
        episodes=8,
        n_battles=4,
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, tmp_path / "target")
    trainer.train()
    path = trainer.save_checkpoint()
    before = path.read_bytes()
    target = FrozenTeam(checkpoint=str(path), team="red")
    r = best_response(target, SMALL_MASAC, TINY, 24, n_battles=4, eval_episodes=10)
    assert path.read_bytes() == before  # the frozen team's file is only read
    assert r.episodes == 24 and r.env_steps > 0 and r.learner == "masac"
    for d in (r.vs_target, r.untrained_vs_target, r.target_self_play):
        assert d["episodes"] == 20  # 10 battles on each side
    # A team against itself on both sides of the same battles wins exactly what it loses.
    assert r.target_self_play["wins"] == r.target_self_play["losses"]
    assert r.target_self_play["reward_diff"] == pytest.approx(0.0, abs=1e-9)
    assert r.reward_gap == pytest.approx(r.vs_target["reward_diff"])
    assert r.as_dict()["target"]["kind"] == "frozen" and r.train_rewards is None

    # A shaped training reward changes what the learner trains on, not what it is judged on.
    shaped = best_response(
        target,
        SMALL_MASAC,
        TINY,
        24,
        n_battles=4,
        eval_episodes=10,
        out_dir=tmp_path / "shaped",
        train_rewards=RewardConfig(boundary=1.0),
    )
    trained_on = json.loads((tmp_path / "shaped" / "config.json").read_text())["scenario"]
    assert trained_on["rewards"]["boundary"] == 1.0 and TINY.rewards.boundary == 0.0
    assert shaped.train_rewards is not None and shaped.train_rewards["boundary"] == 1.0
    # The same fresh network and the same target on the same battles and reward.
    assert shaped.untrained_vs_target == r.untrained_vs_target
    assert shaped.target_self_play == r.target_self_play


def test_the_best_stage_is_chosen_on_held_out_battles_and_is_the_one_evaluated():
    torch.set_num_threads(1)
    target = ScriptedTeam(name="greedy")
    common = dict(n_battles=4, eval_episodes=10, eval_seeds=(11,))
    r = best_response(target, SMALL_MASAC, TINY, 24, snapshots=3, select_seeds=(5,), **common)
    stages = r.snapshots
    assert stages is not None and [s["episodes"] for s in stages] == [20, 20, 20]
    assert [s["episode"] for s in stages] == sorted(s["episode"] for s in stages)
    assert stages[-1]["episode"] == r.episodes >= 24
    score = [((s["wins"] - s["losses"]) / 20, s["reward_diff"]) for s in stages]
    chosen = stages[score.index(max(score))]["episode"]
    assert r.chosen_episode == chosen
    # The stage evaluated is that stage's network: a run stopped there plays the same battles.
    plain = best_response(target, SMALL_MASAC, TINY, chosen, **common)
    assert plain.episodes == chosen
    assert r.vs_target == plain.vs_target
    assert r.untrained_vs_target == plain.untrained_vs_target

    with pytest.raises(ValueError, match="select_seeds must not share a seed"):
        best_response(target, SMALL_MASAC, TINY, 24, snapshots=2, select_seeds=(11,), **common)
    with pytest.raises(ValueError, match=r"snapshots must be between 1 and episodes \(24\)"):
        best_response(target, SMALL_MASAC, TINY, 24, snapshots=25, **common)


@pytest.mark.slow
def test_a_best_response_exploits_a_frozen_team(tmp_path):
    """A fresh MASAC learner trained for 300 episodes against a frozen (untrained, so
    exploitable) MADDPG team beats it far more often than the team beats itself.

    Measured on this 2-core machine (2026-12-15), deterministic for these seeds and one torch
    thread: 86 wins, 52 draws, 62 losses in 200 battles (43%), against 14 wins (7%) for the
    same network before training and 24 (12%) for the target against itself.  (With this
    older recipe a best response to the random rung reached only 63.5%; the test below uses
    the learning tests' current one.)
    """
    from agents.config import MADDPGConfig
    from agents.run_config import MADDPGTeam

    torch.set_num_threads(1)
    run = RunConfig(
        name="frozen-target",
        scenario=FROZEN_SCENARIO,
        red=MADDPGTeam(config=MADDPGConfig(**FROZEN_COMMON)),
        blue=ScriptedTeam(name="random"),
        episodes=1,
        n_battles=1,
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, tmp_path / "target")
    trainer.train()
    target = FrozenTeam(checkpoint=str(trainer.save_checkpoint()), team="red")
    learner = MASACTeam(config=MASACConfig(**FROZEN_COMMON))
    r = best_response(target, learner, FROZEN_SCENARIO, 300, n_battles=16, seed=0)
    assert r.vs_target["win_rate"] >= 0.35, r.vs_target
    assert r.vs_target["win_rate"] >= r.untrained_vs_target["win_rate"] + 0.25
    assert r.vs_target["win_rate"] >= r.target_self_play["win_rate"] + 0.2
    assert r.reward_gap > 10.0


@pytest.mark.slow
def test_a_best_response_to_the_random_team_wins_most_battles_quickly():
    """A fresh MADDPG best response to the random rung, 2200 episodes (330k steps, about 1.5
    CPU minutes), on the learning tests' scenario (with 150 steps) and recipe.

    Measured on this 2-core machine (2026-12-15), deterministic for these seeds and one torch
    thread: 171 wins, 19 draws, 10 losses in 200 battles on both sides (85.5%), against
    65.5% for the same network untrained and 40% for random against itself, with a mean
    reward gap of +93.6 per battle.
    """
    from agents.config import MADDPGConfig
    from agents.run_config import MADDPGTeam
    from tests.test_learning import COMMON

    torch.set_num_threads(1)
    learner = MADDPGTeam(
        config=MADDPGConfig(
            noise_std_start=0.3,
            noise_std_end=0.05,
            noise_decay_steps=600_000,
            **{**COMMON, "hidden": (64, 64)},
        )
    )
    r = best_response(ScriptedTeam(name="random"), learner, SCENARIO_150, 2200, n_battles=256)
    print(r.vs_target, r.untrained_vs_target["win_rate"], r.target_self_play["win_rate"])
    assert r.vs_target["win_rate"] >= 0.8, r.vs_target
    assert r.vs_target["win_rate"] >= r.untrained_vs_target["win_rate"] + 0.15
    assert r.vs_target["win_rate"] >= r.target_self_play["win_rate"] + 0.3
    assert r.reward_gap > 50.0


# The learning tests' scenario with one UAV a side: the tactical rung's duel, without the
# team play (allies' jamming cover) that a short 2 vs 2 training did not learn to beat.
DUEL = LEARNING_SCENARIO.model_copy(update={"n_red": 1, "n_blue": 1})


@pytest.mark.slow
def test_a_best_response_to_the_tactical_rung_beats_its_self_play():
    """A fresh MADDPG best response to the strongest scripted rung, 1 vs 1 on the learning
    tests' scenario (200 steps), the learning test's MADDPG team and recipe, 4400 episodes
    (0.88M steps, 27k updates, about 2 CPU minutes) in 4 stages, the best stage chosen on
    600 other battles: it wins more of 600 battles against tactical (100 per side on each
    of three seeds) than tactical wins against itself, and takes more reward than it gives.

    Measured on this 2-core machine (2026-12-15, Intel, one torch thread): see
    docs/agents.md ("Best response to the tactical rung") for four training seeds.
    """
    from tests.test_learning import TEAMS

    torch.set_num_threads(1)
    r = best_response(
        ScriptedTeam(name="tactical"),
        TEAMS["maddpg"],
        DUEL,
        4400,
        n_battles=256,
        eval_seeds=(1000, 2000, 3000),
        snapshots=4,
        select_seeds=(7000, 7001, 7002),
    )
    print(r.vs_target, r.untrained_vs_target, r.target_self_play, r.reward_gap, r.snapshots)
    mine, itself = r.vs_target, r.target_self_play
    assert mine["episodes"] == itself["episodes"] == 600
    assert mine["win_rate"] >= itself["win_rate"] + 0.05, (mine, itself)
    assert mine["wins"] > mine["losses"] + 50, mine
    assert r.reward_gap > 10.0


def test_an_on_policy_best_response_to_a_frozen_mappo_team(tmp_path):
    """MAPPO is a learner like the others here: it can be the target (a frozen checkpoint)
    and the best response, and stage selection copies its weights and statistics."""
    from agents.ppo_config import MAPPOConfig
    from agents.run_config import MAPPOTeam

    torch.set_num_threads(1)
    mappo = MAPPOTeam(config=MAPPOConfig(hidden=(16, 16), segment_steps=8))
    run = RunConfig(
        name="mappo-target",
        scenario=TINY,
        red=mappo,
        blue=ScriptedTeam(name="random"),
        episodes=16,
        n_battles=8,
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, tmp_path / "target")
    trainer.train()
    target = FrozenTeam(checkpoint=str(trainer.save_checkpoint()), team="red")
    r = best_response(target, mappo, TINY, 48, n_battles=8, eval_episodes=10, snapshots=2)
    assert r.learner == "mappo" and r.episodes >= 48 and r.env_steps > 0
    assert r.chosen_episode in [s["episode"] for s in r.snapshots or []]
    assert r.vs_target["episodes"] == 20
    assert r.target_self_play["wins"] == r.target_self_play["losses"]
