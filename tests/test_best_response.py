"""Best responses against frozen teams (agents.best_response)."""

from __future__ import annotations

import pytest
import torch

from agents.best_response import best_response
from agents.config import MASACConfig
from agents.run_config import FrozenTeam, MASACTeam, RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs.config import ScenarioConfig

TINY = ScenarioConfig(n_red=2, n_blue=2, max_steps=30)
SMALL_MASAC = MASACTeam(
    config=MASACConfig(hidden=(16, 16), batch_size=64, update_every=16, warmup_steps=256)
)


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
    assert r.as_dict()["target"]["kind"] == "frozen"
