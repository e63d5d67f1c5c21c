"""Learning test: MAPPO trained from scratch beats the greedy rung, 5 vs 5, in minutes.

The default 5 vs 5 rules (arena, radar, jamming, weapons, rewards) with the MAPPO presets'
recipe (the heading autopilot, nearest-first slots, the preset's hyperparameters) and a third
of ``mappo-vs-greedy``'s budget: 2M environment steps, about 5 minutes of one CPU core.  No
teacher, no imitation, no scripted action labels: only the simulator's rewards.  Then the
trained red team plays greedy with greedy actions on 800 held-out battles, 400 on each side
(the mirror for blue), beside greedy against itself on the same battles.

The bar is a margin over greedy's own result, not a rate: greedy against itself wins as
often as it loses (41% each here), and the trained team must win at least ``WIN_MARGIN``
more often than greedy does against itself and lose at most ``LOSS_BAR``.  Measured (AMD
EPYC, one thread): 71.0% wins and 13.5% losses at 2M steps; at 1M steps 43.8% and 36.9%,
which is why the budget is not smaller (``docs/agents.md``, "On-policy learners").
"""

import pytest

from agents.evaluate import LearnerPolicy, evaluate
from agents.ppo_config import MAPPOConfig
from agents.run_config import MAPPO_RECIPE, MAPPO_SCENARIO, MAPPOTeam, RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs.config import ScenarioConfig
from envs.scripted import make_policy

pytestmark = pytest.mark.slow

SCENARIO = ScenarioConfig(**MAPPO_SCENARIO)  # 5 vs 5
BUDGET = 2_000_000  # environment steps (battle-steps): 244 updates, about 5 CPU minutes
EVAL_SEEDS = (5101, 5102)  # 200 battles each, per side: 800 battles
WIN_MARGIN = 0.15  # measured: +29.7 points
LOSS_BAR = 0.25  # measured: 13.5%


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
