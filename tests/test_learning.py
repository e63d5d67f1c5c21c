"""Learning tests: a short CPU training must beat the random opponent in 90% of battles.

A small scenario (2 vs 2 in a 2 km arena, 200 steps, 4 missiles, quicker locks) keeps the
budget to a few CPU minutes per algorithm.  Random UAVs often fly out of the small arena, so
an untrained team already "wins" about 70% of battles; what it cannot do is aim (turn onto a
target and hold it in its nose cone to lock) or stay inside the arena while it chases.  So the
test checks both: at least 90% wins in 300 greedy evaluation battles (100 on each of three
seeds), and several times the untrained team's missile kills.  The scenario switches on the
boundary reward term (``docs/environment.md``: the turn that avoids the edge comes 15-30
steps before the crash) and trains with gamma 0.98.

Training is deterministic for fixed seeds and thread count on one machine, but not across
machines: other float kernels (AVX2 against AVX-512) make another run, like another seed.
So the bar is measured over 300 battles, and the time limit is 200 steps (250 for MASAC): at
150 a team on an AVX-512 machine won 82 of 100 where the same code had won 91 on an AVX2 one,
11 of its battles ending in draws (docs/agents.md).
"""

import numpy as np
import pytest
import torch

from agents.config import MADDPGConfig, MASACConfig
from agents.evaluate import LearnerPolicy, evaluate
from agents.learner import native_bfloat16
from agents.run_config import MADDPGTeam, MASACTeam, RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs import core
from envs.config import RewardConfig, ScenarioConfig
from envs.policy import joint_actions
from envs.scripted import make_policy
from envs.state import MISSILE

# One thread and nothing started: any xdist lane may run it (tests/conftest.py).
pytestmark = pytest.mark.in_process

SCENARIO = ScenarioConfig(
    n_red=2,
    n_blue=2,
    arena_size=2000,
    spawn_margin=300,
    spawn_depth=300,
    max_steps=200,
    missiles=4,
    lock_steps=2,
    p_hit=0.6,
    p_hit_tail=0.9,
    rewards=RewardConfig(boundary=0.5),
)
N_BATTLES = 256  # many battles at once: diverse data for the same number of updates
COMMON = dict(
    gamma=0.98,
    batch_size=256,
    update_every=128,
    updates_per_round=4,
    warmup_steps=3000,
    hidden=(128, 128),
    actor_lr=1e-3,
    critic_lr=1e-3,
    critic_input="team",
    share_parameters=True,
)
BUDGET = 480_000  # environment steps (battle-steps), 15k gradient updates: 3-4 CPU minutes
TEAMS = {
    "maddpg": MADDPGTeam(
        config=MADDPGConfig(
            noise_std_start=0.3, noise_std_end=0.05, noise_decay_steps=600_000, **COMMON
        )
    ),
    "masac": MASACTeam(config=MASACConfig(target_entropy=-6.0, **COMMON)),
}


# At least 90% of the evaluation battles (docs/agents.md has the measured numbers).
WINS_AFTER = 90
EVAL_SEEDS = (2024, 4048, 4049)  # 100 battles each


# MASAC's greedy team finishes its battles later than MADDPG's: at 200 steps more of them end
# in draws, and over three training seeds it won 275, 271 and 269-274 of 300 (a bar at the
# edge of its rate); at 250 steps 284, 287 and 275 (docs/agents.md).  The limit is part of
# the scenario, so the evaluation battles use it too.
SCENARIOS = {"maddpg": SCENARIO, "masac": SCENARIO.model_copy(update={"max_steps": 250})}


def against_random(policy, scenario=SCENARIO):
    """Greedy ``policy`` as red against the random rung on the evaluation battles."""
    return evaluate(
        policy, make_policy("random"), scenario, episodes=100, seeds=EVAL_SEEDS, both_sides=False
    )


def missile_kills(red, blue, scenario=SCENARIO, battles: int = 100, seed: int = 2024) -> int:
    """Blue UAVs that red shot down with missiles, over ``battles`` greedy battles."""
    rng = np.random.default_rng(seed)
    state = core.reset(scenario, np.random.default_rng([seed, 7]), battles)
    for _ in range(scenario.max_steps):
        state, res = core.step(
            state, joint_actions(state, scenario, red, blue, rng), scenario, autoreset=False
        )
        if res.done.all():
            break
    return int((state.death_cause[:, scenario.n_red :] == MISSILE).sum())


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # deterministic and, for nets this small, the fastest
    yield
    torch.set_num_threads(threads)


# The fast update recipe (docs/agents.md, "Update precision"): bfloat16 matmuls and the
# split critic input; benchmarks/bench_learner.py times it as ``fused_bf16``.
UPDATES = {"float32": {}, "bfloat16": {"precision": "bfloat16", "split_critic_input": True}}


def with_update(team, update: str):
    config = team.config.model_copy(update=UPDATES[update])
    return team.model_copy(update={"config": config})


NATIVE_BF16 = native_bfloat16(torch.device("cpu"))


@pytest.mark.slow
@pytest.mark.parametrize(
    "update",
    [
        "float32",
        pytest.param(
            "bfloat16",
            marks=pytest.mark.skipif(
                not NATIVE_BF16, reason="no native bfloat16 on this CPU (AMX or AVX512-BF16)"
            ),
        ),
    ],
)
@pytest.mark.parametrize("algorithm", sorted(TEAMS))
def test_short_training_beats_the_random_opponent(algorithm, update, one_thread):
    """The same bar for both update recipes: the fast one must learn as well as float32."""
    scenario = SCENARIOS[algorithm]
    run = RunConfig(
        scenario=scenario,
        red=with_update(TEAMS[algorithm], update),
        blue=ScriptedTeam(name="random"),
        episodes=10**6,
        n_battles=N_BATTLES,
        replay={"capacity": 200_000},
        seed=0,
    )
    trainer = LocalTrainer(run)
    learner = trainer.teams["red"].learner
    random_team = make_policy("random")

    untrained = against_random(LearnerPolicy(learner), scenario)
    untrained_kills = missile_kills(LearnerPolicy(learner), random_team, scenario)
    while trainer.env_steps < BUDGET:
        trainer.collect()
        trainer.learn()
    kills = missile_kills(LearnerPolicy(learner), random_team, scenario)
    ev = against_random(LearnerPolicy(learner), scenario)
    print(
        f"{algorithm} ({update}): W/D/L against random untrained {untrained.as_red.wins}/"
        f"{untrained.as_red.draws}/{untrained.as_red.losses}, trained {ev.as_red.wins}/"
        f"{ev.as_red.draws}/{ev.as_red.losses} after {trainer.env_steps} steps; missile kills "
        f"in 100 battles {untrained_kills} -> {kills}"
    )
    assert np.isfinite(trainer.last_metrics["red"]["critic_loss"])
    # The cadence the learner config asks for (the Ray pipeline's rate limiter must keep it:
    # tests/test_equivalence.py): its updates per environment step after the warm-up.
    cadence = run.red.config
    per_step = cadence.updates_per_round / cadence.update_every
    expected = (trainer.env_steps - cadence.warmup_steps) * per_step
    assert learner.updates == pytest.approx(expected, rel=0.05)
    n = 100 * len(EVAL_SEEDS)
    assert ev.as_red.wins >= WINS_AFTER * n // 100, f"{algorithm} won {ev.as_red.wins} of {n}"
    assert kills >= 2 * untrained_kills + 20, f"{algorithm} shot down {kills} enemies"
