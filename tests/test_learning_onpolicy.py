"""Learning test: MAPPO trained from scratch beats the greedy rung, 5 vs 5, in minutes.

The default 5 vs 5 rules (arena, radar, jamming, weapons, rewards) with the MAPPO presets'
recipe (the heading autopilot, nearest-first slots, the preset's hyperparameters) on the MLP
(``mappo-vs-greedy`` itself flies the set encoder, which learns more per step but costs
about three times the MLP's update, too slow for this suite) and half of the preset's
budget: 3M environment steps, about 5 minutes of one CPU core.  No
teacher, no imitation, no scripted action labels: only the simulator's rewards.  Then the
trained red team plays greedy with greedy actions on 800 held-out battles, 400 on each side
(the mirror for blue), beside greedy against itself on the same battles.

The bar is a margin over greedy's own result, not a rate: greedy against itself wins as
often as it loses (41% each here), and the trained team must win at least ``WIN_MARGIN``
more often than greedy does against itself and lose at most ``LOSS_BAR``.  Measured
2026-12-20 (AMD EPYC, one thread, the rewards since issue 19's crash rule), training seed 0
and 1: at 2M steps 39.1% / 40.9% and 47.3% / 36.3% (wins / losses), at 3M 47.9% / 33.6% and
59.6% / 25.0%, at 4M 50.5% / 31.9% and 64.3% / 20.4%.  Before the crash rule this test ran
2M steps and measured 71.0% / 13.5% on seed 0, with a bar of +15 points and 25%; a seed's
trajectory also differs between machines (the same code passed that bar on CI's and missed
it here), so the bar sits below the weaker seed's 3M result rather than at the better one's
(``docs/agents.md``, "On-policy learners").
"""

import pytest

from agents.evaluate import LearnerPolicy, evaluate
from agents.ppo_config import MAPPOConfig
from agents.run_config import MAPPO_RECIPE, MAPPO_SCENARIO, MAPPOTeam, RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs.config import ScenarioConfig
from envs.scripted import make_policy

pytestmark = [pytest.mark.slow, pytest.mark.in_process]

SCENARIO = ScenarioConfig(**MAPPO_SCENARIO)  # 5 vs 5
BUDGET = 3_000_000  # environment steps (battle-steps): 366 updates, about 5 CPU minutes
EVAL_SEEDS = (5101, 5102)  # 200 battles each, per side: 800 battles
WIN_MARGIN = 0.05  # measured at 3M: +6.6 and +18.4 points (seeds 0 and 1)
LOSS_BAR = 0.35  # measured at 3M: 33.6% and 25.0%


def test_mappo_beats_greedy_from_scratch(tmp_path):
    import torch

    torch.set_num_threads(1)
    run = RunConfig(
        name="learning-mappo",
        scenario=SCENARIO,
        red=MAPPOTeam(config=MAPPOConfig(**MAPPO_RECIPE)),
        blue=ScriptedTeam(name="greedy"),
        episodes=10**7,
        n_battles=256,
        checkpoint_every=0,
        seed=0,
    )
    trainer = LocalTrainer(run)

    def stop_at_budget(t: LocalTrainer) -> None:
        if t.env_steps >= BUDGET:
            t.book.stop("budget reached")

    trainer.train(on_episode=stop_at_budget)
    assert trainer.env_steps >= BUDGET
    red = trainer.teams["red"].learner
    assert red is not None and red.updates >= BUDGET // (256 * 32) - 1
    trained = evaluate(LearnerPolicy(red), make_policy("greedy"), SCENARIO, 200, EVAL_SEEDS).total
    itself = evaluate(make_policy("greedy"), make_policy("greedy"), SCENARIO, 200, EVAL_SEEDS).total
    wins, losses = trained.win_rate, trained.losses / trained.episodes
    print(f"trained {trained}, greedy against itself {itself}")
    assert wins >= itself.win_rate + WIN_MARGIN, (trained, itself)
    assert losses <= LOSS_BAR, (trained, itself)
