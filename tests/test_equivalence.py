"""The Ray pipeline and the single-process trainer give statistically equivalent results.

Same code, different plumbing: one process stepping battles and updating in turn, against
Ray workers, a rate-limited replay actor and a learner actor.

* With fixed policies (tactical red against greedy blue) both must produce the same
  distribution of episodes: outcomes, lengths, returns and kills, compared with two-sample
  z-tests over independent battles (each Ray worker plays its own battles).
* The team that the Ray pipeline trains with the learning test's whole recipe and budget must
  keep the single-process cadence (the learner config's gradient updates per environment
  step, which tests/test_learning.py checks in process, and the samples per inserted
  transition the config asks for) and be as strong as the one the single-process trainer
  makes (tests/test_learning.py): the same bar on the same evaluation battles, more than
  twice the untrained team's missile kills plus 20 and at least 90 wins in 100 greedy
  battles against random, less the evaluation's sampling error (5) since a Ray run is not
  deterministic.  Through Ray the workers act with weights a version or two old, so this
  checks that the plumbing (chunks, rate limiter, prefetching, weight versions) does not
  cost learning.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import torch

from agents.run_config import RunConfig, ScriptedTeam
from agents.trainer import LocalTrainer
from envs.config import ScenarioConfig
from services.runtime.coordinator import RunCoordinator
from tests.test_learning import (
    BUDGET,
    EVAL_SEEDS,
    N_BATTLES,
    SCENARIO,
    TEAMS,
    WINS_AFTER,
    against_random,
    missile_kills,
)


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    import ray

    from services.runtime.ray_runtime import ensure_ray

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    ensure_ray()
    yield
    ray.shutdown()
    torch.set_num_threads(threads)


def z(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample z statistic of the means of independent samples."""
    se = math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    return abs(a.mean() - b.mean()) / max(se, 1e-12)


def column(history, name: str) -> np.ndarray:
    return np.array([getattr(r, name) for r in history], dtype=float)


def test_fixed_policies_give_the_same_episodes_through_ray_and_in_process(tmp_path):
    run = RunConfig(
        scenario=ScenarioConfig(),
        red=ScriptedTeam(name="tactical"),
        blue=ScriptedTeam(name="greedy"),
        episodes=400,
        n_battles=32,
        checkpoint_every=0,
        seed=1,
        distributed={"workers": 2, "steps_per_call": 20},
    )
    local = LocalTrainer(run).train().history
    ray_run = RunCoordinator(run, tmp_path).run()
    remote = ray_run.history
    assert len(local) == len(remote) == 400
    assert len(ray_run.episodes_by_worker) == 2
    for name in ("red_outcome", "length", "red_return", "blue_return", "red_kills", "blue_kills"):
        a, b = column(local, name), column(remote, name)
        assert z(a, b) < 3.5, f"{name}: local {a.mean():.3f}, ray {b.mean():.3f}"
    # Not the same battles: the workers play their own (a shared stream would make the
    # z-tests above meaningless).
    assert column(local, "length").tolist() != column(remote, "length").tolist()


# The learning test's bar (percent of the evaluation battles) less a margin: the
# single-process run is deterministic on a machine, so its bar is checked against exactly
# the run measured there; a Ray run is not (workers and learner interleave as they may).
RAY_WINS = WINS_AFTER - 5


def stop_at_budget(coordinator: RunCoordinator, env_steps: int) -> None:
    """Stop the run once it has played ``env_steps`` environment steps (or has ended)."""
    while coordinator.status().env_steps < env_steps:
        if coordinator.stopped_reason is not None or coordinator.finished:
            return
        time.sleep(0.05)
    coordinator.stop(f"the budget of {env_steps} environment steps")


# The suite's 600 s limit (pyproject.toml) is a guard against hangs; this test's Ray training
# is the longest in the suite and its wall time follows the machine: 358 s on a quiet
# 2-core machine, 515 s on the same machine in a slow hour (2026-12-25), past 600 s with a
# third xdist lane beside it.  Its budget is in environment steps, so a slower machine only
# takes longer.
@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_a_team_trained_through_ray_is_as_strong_as_one_trained_in_process(tmp_path):
    from agents.evaluate import LearnerPolicy
    from envs.scripted import make_policy
    from services.jobs.policies import checkpoint_policy

    run = RunConfig(
        scenario=SCENARIO,
        red=TEAMS["maddpg"],
        blue=ScriptedTeam(name="random"),
        episodes=10**6,  # stopped at the learning test's budget of environment steps
        n_battles=N_BATTLES,
        replay={"capacity": 200_000},
        checkpoint_every=0,
        seed=0,
        distributed={"workers": 1, "steps_per_call": 25},
    )
    random_team = make_policy("random")
    untrained = LearnerPolicy(LocalTrainer(run).teams["red"].learner)  # the same initial nets
    untrained_kills = missile_kills(untrained, random_team)
    coordinator = RunCoordinator(run, tmp_path)
    # The in-process test trains for BUDGET steps; an episode budget would give the Ray team
    # less (battles that end early: 59% of it, 282k steps, in one run that then missed the bar).
    watcher = threading.Thread(target=stop_at_budget, args=(coordinator, BUDGET), daemon=True)
    watcher.start()
    result = coordinator.run()
    watcher.join(timeout=5)
    trained = checkpoint_policy(next((tmp_path / "checkpoints").glob("ckpt-*.pt")), "red", SCENARIO)
    ev = against_random(trained)
    n = 100 * len(EVAL_SEEDS)
    kills = missile_kills(trained, random_team)
    print(
        f"through Ray: {ev.as_red.wins}/{ev.as_red.draws}/{ev.as_red.losses} after "
        f"{result.env_steps} steps, {result.updates['red']} updates, policy lag "
        f"{result.policy_lag}; missile kills {untrained_kills} -> {kills}"
    )
    # The same training as the in-process team had, up to the calls in flight at the stop,
    # and the rate limiter held the single-process cadence (tests/test_learning.py checks it
    # in process): the learner config's updates per environment step, and the samples per
    # inserted transition it asks for.  The calls in flight at the stop are played but not
    # learned from (about 10k steps and 400 updates short of the cadence on this recipe at
    # any budget), so the updates are those of the budget.
    assert BUDGET <= result.env_steps <= 1.05 * BUDGET
    cadence = TEAMS["maddpg"].config
    per_step = cadence.updates_per_round / cadence.update_every
    expected = (BUDGET - cadence.warmup_steps) * per_step
    assert result.updates["red"] == pytest.approx(expected, rel=0.05)
    spi = result.samples_per_insert["red"]
    assert spi["held"] == pytest.approx(spi["target"], rel=0.05)
    assert ev.as_red.wins >= RAY_WINS * n // 100, f"won {ev.as_red.wins} of {n} battles"
    assert kills >= 2 * untrained_kills + 20, f"shot down {kills} enemies"
