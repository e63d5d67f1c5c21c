"""Learning tests: a short CPU training must learn to shoot the random opponent down.

A small scenario (2 vs 2 in a 2 km arena, 150 steps, 4 missiles, quicker locks) keeps the
budget to a few CPU minutes per algorithm.  Winning against random play is a poor measure
here: random UAVs often fly out of the small arena, so even an untrained team "wins" most
battles.  What the untrained team cannot do is aim: it must turn onto a target and hold it in
its nose cone to lock.  So the test counts enemies shot down by missiles, before and after
training, on the same 100 evaluation battles.  Training is deterministic for fixed seeds and
thread count, so the thresholds are checked against exactly the run measured here.
"""

import numpy as np
import pytest
import torch

from agents.config import MADDPGConfig, MASACConfig
from agents.evaluate import LearnerPolicy, evaluate
from agents.run_config import MADDPGTeam, MASACTeam, RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs import core
from envs.config import ScenarioConfig
from envs.policy import joint_actions
from envs.scripted import make_policy
from envs.state import MISSILE

SCENARIO = ScenarioConfig(
    n_red=2,
    n_blue=2,
    arena_size=2000,
    spawn_margin=300,
    spawn_depth=300,
    max_steps=150,
    missiles=4,
    lock_steps=2,
    p_hit=0.6,
    p_hit_tail=0.9,
)
COMMON = dict(
    batch_size=256,
    update_every=16,
    updates_per_round=4,
    warmup_steps=3000,
    hidden=(64, 64),
    actor_lr=1e-3,
    critic_lr=1e-3,
    critic_input="team",
    share_parameters=True,
)
TEAMS = {
    "maddpg": (
        MADDPGTeam(
            config=MADDPGConfig(
                noise_std_start=0.3, noise_std_end=0.05, noise_decay_steps=150_000, **COMMON
            )
        ),
        60_000,
    ),
    "masac": (MASACTeam(config=MASACConfig(**COMMON)), 45_000),
}


# Measured on this 2-core machine (2026-12-14): MADDPG 32 -> 67 and MASAC 3 -> 47 enemies shot
# down over the 100 evaluation battles (of 200 possible), W/D/L against random 47/18/35 and
# 71/19/10.  The target (>= 90% wins in a few CPU minutes) is not reached yet: see
# docs/agents.md.
KILLS_AFTER = 40


def missile_kills(red, blue, battles: int = 100, seed: int = 2024) -> int:
    """Blue UAVs that red shot down with missiles, over ``battles`` greedy battles."""
    rng = np.random.default_rng(seed)
    state = core.reset(SCENARIO, np.random.default_rng([seed, 7]), battles)
    for _ in range(SCENARIO.max_steps):
        state, res = core.step(
            state, joint_actions(state, SCENARIO, red, blue, rng), SCENARIO, autoreset=False
        )
        if res.done.all():
            break
    return int((state.death_cause[:, SCENARIO.n_red :] == MISSILE).sum())


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # deterministic and, for nets this small, the fastest
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", sorted(TEAMS))
def test_short_training_beats_the_random_opponent(algorithm, one_thread):
    team, budget = TEAMS[algorithm]
    run = RunConfig(
        scenario=SCENARIO,
        red=team,
        blue=ScriptedTeam(name="random"),
        episodes=10**6,
        n_battles=32,
        replay={"capacity": 200_000},
        seed=0,
    )
    trainer = LocalTrainer(run)
    learner = trainer.teams["red"].learner
    random_team = make_policy("random")

    untrained_kills = missile_kills(LearnerPolicy(learner), random_team)
    while trainer.env_steps < budget:
        trainer.collect()
        trainer.learn()
    kills = missile_kills(LearnerPolicy(learner), random_team)
    ev = evaluate(
        LearnerPolicy(learner), random_team, SCENARIO, episodes=100, seeds=(2024,), both_sides=False
    )
    print(
        f"{algorithm}: missile kills in 100 battles untrained {untrained_kills}, trained "
        f"{kills} after {trainer.env_steps} steps; trained W/D/L {ev.as_red.wins}/"
        f"{ev.as_red.draws}/{ev.as_red.losses}"
    )
    assert np.isfinite(trainer.last_metrics["red"]["critic_loss"])
    assert kills >= KILLS_AFTER, f"{algorithm} shot down {kills} enemies in 100 battles"
    assert kills >= untrained_kills + 25
    assert ev.as_red.wins > ev.as_red.losses
