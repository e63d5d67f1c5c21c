"""Every run writes TensorBoard event files that TensorBoard's own reader loads.

The files are read back with ``tensorboard``'s ``EventAccumulator`` (what ``tensorboard
--logdir`` runs), and each point is checked against the run's ``metrics.csv``.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader
from tensorboard.compat.proto.event_pb2 import SessionLog

from agents import checkpoint, run_folder
from agents.tensorboard_log import POINTS, every_for
from agents.trainer import LocalTrainer
from tests import helpers

pytestmark = pytest.mark.in_process


def board(run_dir: Path) -> EventAccumulator:
    acc = EventAccumulator(str(run_dir / run_folder.TENSORBOARD), size_guidance={"scalars": 0})
    acc.Reload()
    return acc


def rows(run_dir: Path) -> dict[int, dict[str, float]]:
    with (run_dir / run_folder.METRICS).open(newline="") as f:
        return {int(r["episode"]): {k: float(v) for k, v in r.items()} for r in csv.DictReader(f)}


def small_run(**kw):
    base = dict(episodes=24, replay={"capacity": 5000}, checkpoint_every=8, seed=3)
    return helpers.small_run(learner=dict(update_every=8, warmup_steps=64), **{**base, **kw})


def test_a_local_run_draws_its_window_rates_means_and_losses(tmp_path):
    run = small_run()
    LocalTrainer(run, tmp_path).train()
    acc = board(tmp_path)
    tags = set(acc.Tags()["scalars"])
    assert {
        "win_rate/red",
        "win_rate/blue",
        "win_rate/draw",
        "reward/red_mean",
        "reward/blue_mean",
        "kills/red_mean",
        "episode/length_mean",
        "learner/red_critic_loss",
        "learner/blue_actor_loss",
    } <= tags
    csv_rows = rows(tmp_path)
    red = acc.Scalars("win_rate/red")
    assert [e.step for e in red] == list(range(1, 25))  # every_for(24) == 1
    for event in red:
        assert event.value == pytest.approx(csv_rows[event.step]["red_win_rate"], abs=1e-6)
    window = [csv_rows[s]["red_return"] for s in range(max(1, 25 - run.metrics_window), 25)]
    last_mean = acc.Scalars("reward/red_mean")[-1]
    assert last_mean.step == 24
    assert last_mean.value == pytest.approx(sum(window) / len(window), rel=1e-5)


def test_a_resumed_run_has_each_episode_once(tmp_path):
    run = small_run()
    LocalTrainer(run, tmp_path).train(stop_at=16)  # points 1..16 written, then interrupted
    resumed = LocalTrainer(run, tmp_path)
    resumed.restore(checkpoint.load(run_folder.path_for(tmp_path, 8)))
    resumed.train()  # episodes 9..24 again, from the checkpoint of episode 8
    # The resumed run's file opens with a purge from episode 9: what TensorBoard reads to
    # drop the interrupted run's points past the checkpoint.
    first, resumed_file = sorted((tmp_path / run_folder.TENSORBOARD).iterdir())
    purge = next(e for e in EventFileLoader(str(resumed_file)).Load() if e.HasField("session_log"))
    assert purge.session_log.status == SessionLog.START and purge.step == 9
    csv_rows = rows(tmp_path)
    red = board(tmp_path).Scalars("win_rate/red")
    assert [e.step for e in red] == list(range(1, 25))
    for event in red:
        assert event.value == pytest.approx(csv_rows[event.step]["red_win_rate"], abs=1e-6)


def test_a_run_stopped_between_points_still_draws_its_last_episode(tmp_path):
    run = small_run(episodes=5000, checkpoint_every=0)  # a point every 5 episodes
    done = LocalTrainer(run, tmp_path).train(stop_at=12).episodes  # whole steps of battles
    assert done % 5
    steps = [e.step for e in board(tmp_path).Scalars("win_rate/red")]
    assert steps == [*range(5, done, 5), done]


def test_a_long_run_keeps_about_a_thousand_points_a_curve():
    for episodes in (1, 999, 1000, 1001, 6000, 150_000):
        every = every_for(episodes)
        points = episodes // every + (episodes % every > 0)  # the multiples, and the last
        assert points <= POINTS + 1
        assert every == 1 or points > POINTS // 2
