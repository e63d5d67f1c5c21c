"""The Ray pipeline on a real local Ray: exact episode counts, the held ratio, scaling, failures.

Every run here is small (2 vs 2, 30-step battles, 16x16 networks) so that the pipeline's
plumbing, not the learning, is what takes the time.
"""

from __future__ import annotations

import contextlib
import csv
import os
import signal
import threading
import time

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from agents import checkpoint, run_folder
from agents.config import MADDPGConfig, MASACConfig
from agents.run_config import MADDPGTeam, MASACTeam, RunConfig, ScriptedTeam
from services.runtime.coordinator import RunCoordinator
from tests.helpers import SMALL_LEARNER as SMALL
from tests.helpers import small_run


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    import ray

    from services.runtime.ray_runtime import ensure_ray

    ensure_ray()
    yield
    ray.shutdown()


def rows(path):
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def exact_count(result, run, out):
    """The run ends at its budget, and every counted episode came from exactly one report."""
    assert result.episodes == run.episodes
    assert sum(result.episodes_by_worker.values()) == run.episodes
    numbers = [int(r["episode"]) for r in rows(out / "metrics.csv")]
    assert numbers == list(range(1, run.episodes + 1))


@contextlib.contextmanager
def in_background(coordinator):
    """Run the coordinator in a thread; a failing test stops it instead of leaving it running."""
    box = {}
    thread = threading.Thread(target=lambda: box.setdefault("result", coordinator.run()))
    thread.start()
    try:
        yield thread, box
    finally:
        if thread.is_alive() and "result" not in box:
            coordinator.stop("test ended")
        thread.join(timeout=300)


def wait_for(predicate, timeout=120.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.1)


@pytest.mark.parametrize("workers", [1, 3])
def test_a_run_holds_samples_per_insert_with_any_number_of_workers(tmp_path, workers):
    run = small_run(distributed={"workers": workers})
    result = RunCoordinator(run, tmp_path).run()
    exact_count(result, run, tmp_path)
    assert len(result.episodes_by_worker) == workers
    assert all(n > 0 for n in result.episodes_by_worker.values())
    for team, spi in result.samples_per_insert.items():
        assert spi["target"] == pytest.approx(64 / 32)
        # Within the limiter's bound at every moment, and close to the target at the end.
        assert spi["max_abs_lag"] <= spi["error_buffer"] + 80 * spi["target"] + 64, team
        assert spi["held"] == pytest.approx(spi["target"], rel=0.25), team
        assert result.updates[team] > 0
    for name in ("config.json", "metrics.csv", "throughput.csv", "summary.json"):
        assert (tmp_path / name).exists(), name
    assert (tmp_path / "win_rate.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "checkpoints" / f"ckpt-{run.episodes:08d}.pt").exists()
    # TensorBoard's reader finds the episode curves and the throughput rows of a Ray run.
    curves = EventAccumulator(str(tmp_path / "tensorboard")).Reload()
    tags = set(curves.Tags()["scalars"])
    assert {"win_rate/red", "learner/red_critic_loss", "policy_lag/p95"} <= tags
    steps = [e.step for e in curves.Scalars("throughput/env_steps_per_s")]
    assert steps and steps == sorted(steps) and steps[-1] == run.episodes
    assert result.policy_lag["p50"] >= 0


def test_teachers_labels_travel_from_the_workers_through_the_replay_to_the_learners(tmp_path):
    run = small_run(
        red=MASACTeam(config=MASACConfig(teacher="greedy", **SMALL)),
        blue=MADDPGTeam(config=MADDPGConfig(teacher="tactical", teacher_weight=0.5, **SMALL)),
        episodes=40,
    )
    coordinator = RunCoordinator(run, tmp_path)
    result = coordinator.run()
    exact_count(result, run, tmp_path)
    assert result.updates["red"] > 0 and result.updates["blue"] > 0
    assert {"imitation_loss", "teacher_distance", "teacher_kept"} <= set(
        coordinator.last_metrics["red"]
    )
    assert coordinator.last_metrics["blue"]["teacher_weight"] == 0.5


def test_scale_up_and_down_and_a_killed_worker_keep_the_count_exact(tmp_path):
    run = small_run(episodes=400, red=ScriptedTeam(name="greedy"))
    coordinator = RunCoordinator(run, tmp_path)
    with in_background(coordinator) as (thread, box):
        wait_for(lambda: coordinator.log.episodes >= 40)
        coordinator.scale(3)
        wait_for(lambda: len(coordinator.worker_pids()) == 3)
        wait_for(lambda: coordinator.log.episodes >= 120)
        victim, pid = max(coordinator.worker_pids().items())
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: any(f"worker {victim} died" in e for e in coordinator.events))
        wait_for(lambda: len(coordinator.worker_pids()) == 3)  # replaced
        wait_for(lambda: coordinator.log.episodes >= 250)
        coordinator.scale(1)
        thread.join(timeout=300)
    result = box["result"]
    exact_count(result, run, tmp_path)
    assert len(result.episodes_by_worker) >= 4  # the first, two added, one replacement
    assert any("retired" in e for e in result.events)
    assert result.stopped_reason is None


def test_a_killed_learner_restarts_from_the_last_checkpoint(tmp_path):
    # Retention on: the restart needs only the newest checkpoint, and pruning must spare it.
    run = small_run(
        episodes=300, checkpoint_every=60, keep_checkpoints=1, keep_checkpoint_every=120
    )
    coordinator = RunCoordinator(run, tmp_path)
    ckpts = tmp_path / "checkpoints"
    with in_background(coordinator) as (thread, box):
        # ckpt-*.pt only: a checkpoint being written is a .pt.tmp until it is complete.
        wait_for(lambda: ckpts.exists() and any(ckpts.glob("ckpt-*.pt")))
        first = sorted(ckpts.glob("ckpt-*.pt"))[0]
        saved_updates = checkpoint.load(first)["teams"]["red"]["updates"]
        os.kill(coordinator.learner_pids["red"], signal.SIGKILL)
        thread.join(timeout=300)
    result = box["result"]
    exact_count(result, run, tmp_path)
    died = [e for e in result.events if e.startswith("learner red died")]
    assert died and "restarted from the last checkpoint" in died[0]
    assert result.updates["red"] > saved_updates
    assert result.stopped_reason is None
    # Left: the final checkpoint and the first past each of 120 and 240 episodes.
    episodes = sorted(run_folder.episode_of(p) or 0 for p in ckpts.glob("ckpt-*.pt"))
    assert episodes[-1] == result.episodes and len(episodes) <= 3
    assert [e // 120 for e in episodes[:-1]] == sorted({e // 120 for e in episodes[:-1]})


@pytest.mark.parametrize("shards", [1, 2])
def test_a_killed_replay_shard_is_replaced_and_the_count_stays_exact(tmp_path, shards):
    run = small_run(episodes=300, distributed={"workers": 2, "replay_shards": shards})
    coordinator = RunCoordinator(run, tmp_path)
    with in_background(coordinator) as (thread, box):
        wait_for(lambda: coordinator.log.episodes >= 80)
        before = dict(coordinator.updates)
        os.kill(coordinator.shard_pids()[0], signal.SIGKILL)
        wait_for(lambda: any("replay shard 0 died" in e for e in coordinator.events))
        thread.join(timeout=300)
    result = box["result"]
    exact_count(result, run, tmp_path)
    assert sum("replay shard 0 died" in e for e in result.events) == 1
    assert result.stopped_reason is None
    for team in result.updates:  # the learners went on learning from the new shard
        assert result.updates[team] > before[team], team
    assert len(result.samples_per_insert) == 2  # the ratio is read from the live shards


def test_stop_then_resume_from_the_folder(tmp_path):
    run = small_run(episodes=200, checkpoint_every=40)
    coordinator = RunCoordinator(run, tmp_path)
    with in_background(coordinator) as (thread, _):
        wait_for(lambda: coordinator.log.episodes >= 90)
        coordinator.stop()
        thread.join(timeout=300)
    assert coordinator.stopped_reason == "stopped"
    latest = sorted((tmp_path / "checkpoints").glob("ckpt-*.pt"))[-1]
    payload = checkpoint.load(latest)
    stopped_at = payload["episodes"]
    assert 90 <= stopped_at < 200

    bigger = small_run(episodes=200, checkpoint_every=40, distributed={"workers": 2})
    resumed = RunCoordinator(bigger, tmp_path)
    resumed.restore(payload)
    result = resumed.run()
    assert result.episodes == 200
    numbers = [int(r["episode"]) for r in rows(tmp_path / "metrics.csv")]
    assert numbers == list(range(1, 201))
    assert result.updates["red"] > payload["teams"]["red"]["updates"]
    # New workers after the resume: fresh ids, so fresh battles.
    assert min(k for k in result.worker_nodes) >= payload_next_worker(payload)


def test_a_poll_while_a_host_resumes_feeds_only_new_episodes(tmp_path, monkeypatch):
    """A control plane that polls a resuming host while it restores the checkpoint must not
    get the restored episodes again (it has stored them): seen once in the suite as a
    resumed run's episodes 1-20 stored twice."""
    from services.runtime.run_host import RunHost

    first = small_run(episodes=20, checkpoint_every=20)
    RunCoordinator(first, tmp_path).run()
    restored, polled = threading.Event(), threading.Event()
    restore = RunCoordinator.restore

    def restore_then_let_a_poll_in(self, payload):
        restore(self, payload)
        restored.set()
        polled.wait(timeout=30)  # the history is back, the feed's cursors not yet set

    monkeypatch.setattr(RunCoordinator, "restore", restore_then_let_a_poll_in)
    again = small_run(episodes=40, checkpoint_every=20)
    host = RunHost(again.model_dump_json(), str(tmp_path), resume=True)
    assert restored.wait(timeout=60)
    during = host.poll(0)
    polled.set()
    assert host.wait(timeout=300) == "succeeded"
    after = host.poll(0)
    assert not [i for i in during.items if i.kind == "episode" and i.payload["episode"] <= 20]
    episodes = [i.payload["episode"] for i in after.items if i.kind == "episode"]  # none acked
    assert episodes == list(range(21, 41)) and after.status.episodes == 40


def payload_next_worker(payload) -> int:
    import json

    return json.loads(payload["distributed"])["next_worker_id"]


def test_refusals_name_the_range(tmp_path):
    run = small_run()
    coordinator = RunCoordinator(run, tmp_path)
    with pytest.raises(ValueError, match=r"workers must be between 1 and \d+"):
        coordinator.scale(10_000)
    with pytest.raises(ValueError, match="workers must be between"):
        coordinator.scale(0)
    too_many = small_run(distributed={"workers": 1000})
    with pytest.raises(ValueError, match="workers must be between 1 and"):
        RunCoordinator(too_many, tmp_path / "x").start()
    other = small_run(seed=99)
    with pytest.raises(ValueError, match="another run configuration.*seed"):
        RunCoordinator(other).restore(
            {"run_config": run.model_dump_json(), "episodes": 0}  # only the config is read
        )


def test_a_worker_plays_the_scripted_curriculum_at_the_runs_steps():
    import ray

    from services.runtime.rollout_worker import RolloutWorker

    class Shard:  # takes every chunk, as a replay shard with room does
        class insert:  # lower case: the shape of a Ray actor method
            @staticmethod
            def remote(chunk):
                return ray.put(True)

    ramp = ScriptedTeam(name="greedy", strength=1.0, strength_start=0.2, ramp_steps=1000)
    worker = RolloutWorker(small_run(blue=ramp).model_dump_json(), 0, Shard())
    for env_steps in (0, 500, 5000):  # what the coordinator passes with each call
        out = worker.rollout({}, env_steps)
        assert out.transitions > 0
        assert worker.teams["blue"].policy.strength == pytest.approx(ramp.strength_at(env_steps))


# -- the on-policy path: segments from the workers, each consumed once -------------------------

PPO_SMALL = dict(hidden=(16, 16), segment_steps=10, epochs=2, minibatches=2)


def ppo_run(**kw) -> RunConfig:
    from agents.ppo_config import MAPPOConfig
    from agents.run_config import MAPPOTeam

    return small_run(
        **{
            "red": MAPPOTeam(config=MAPPOConfig(**PPO_SMALL)),
            "blue": ScriptedTeam(name="greedy"),
            **kw,
        }
    )


def segments_add_up(result, coordinator):
    """Every segment a worker made was consumed, dropped as stale, lost, or is still queued."""
    for team, c in result.segments.items():
        left = coordinator.segments.pending(team)
        assert c["made"] == c["consumed"] + c["stale"] + c["lost"] + left, (team, c, left)
        assert c["consumed"] > 0


@pytest.mark.parametrize("workers", [1, 2])
def test_an_on_policy_run_consumes_each_segment_once(tmp_path, workers):
    run = ppo_run(distributed={"workers": workers}, checkpoint_every=60)
    coordinator = RunCoordinator(run, tmp_path)
    result = coordinator.run()
    exact_count(result, run, tmp_path)
    segments_add_up(result, coordinator)
    c = result.segments["red"]
    assert c["lost"] == 0  # no learner died
    # One worker's segments are at most a version behind.  With two, a worker slowed by the
    # machine (two test lanes on two cores) can fall more than max_policy_lag behind while
    # the other feeds the learner: such a segment is dropped, never used (the lag bound
    # below), and it stays rare.
    assert c["stale"] == 0 if workers == 1 else c["stale"] <= c["consumed"] // 4, c
    # One update per learner call, on all the segments queued when it started.
    assert 0 < result.updates["red"] <= c["consumed"]
    assert result.policy_lag["max"] <= run.red.config.max_policy_lag
    assert result.samples_per_insert == {}  # no replay at all in a pure on-policy run
    assert not coordinator.shards
    for name in ("config.json", "metrics.csv", "throughput.csv", "summary.json", "win_rate.png"):
        assert (tmp_path / name).exists(), name
    assert {"value_loss", "approx_kl", "entropy"} <= set(coordinator.last_metrics["red"])
    saved = checkpoint.load(tmp_path / "checkpoints" / f"ckpt-{run.episodes:08d}.pt")
    assert saved["teams"]["red"]["algorithm"] == "mappo"
    assert saved["teams"]["red"]["updates"] == result.updates["red"]


def test_mappo_red_against_maddpg_blue_in_one_run(tmp_path):
    from agents.ppo_config import MAPPOConfig
    from agents.run_config import MAPPOTeam

    # Red imitates tactical until the middle of the run (about 3,600 steps): the workers
    # label its segments, then stop, and the learner takes both kinds.
    taught = MAPPOConfig(**PPO_SMALL, teacher="tactical", teacher_decay_steps=1500)
    run = ppo_run(red=MAPPOTeam(config=taught), blue=MADDPGTeam(config=MADDPGConfig(**SMALL)))
    coordinator = RunCoordinator(run, tmp_path)
    result = coordinator.run()
    exact_count(result, run, tmp_path)
    segments_add_up(result, coordinator)
    assert result.updates["red"] > 0 and result.updates["blue"] > 0
    assert result.env_steps > 1500 and result.segments["red"]["lost"] == 0
    assert coordinator.last_metrics["red"]["teacher_weight"] == 0.0
    assert "imitation_loss" not in coordinator.last_metrics["red"]
    assert set(result.samples_per_insert) == {"blue"}  # only the off-policy team has a replay
    assert result.samples_per_insert["blue"]["held"] == pytest.approx(
        result.samples_per_insert["blue"]["target"], rel=0.3
    )


def test_on_policy_scaling_and_a_killed_worker_keep_the_count_exact(tmp_path):
    run = ppo_run(episodes=400, distributed={"worker_cpus": 0.25})
    coordinator = RunCoordinator(run, tmp_path)
    with in_background(coordinator) as (thread, box):
        wait_for(lambda: coordinator.log.episodes >= 40)
        coordinator.scale(3)
        wait_for(lambda: len(coordinator.worker_pids()) == 3)
        wait_for(lambda: coordinator.log.episodes >= 120)
        victim, pid = max(coordinator.worker_pids().items())
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: any(f"worker {victim} died" in e for e in coordinator.events))
        wait_for(lambda: len(coordinator.worker_pids()) == 3)  # replaced
        wait_for(lambda: coordinator.log.episodes >= 250)
        coordinator.scale(1)
        thread.join(timeout=300)
    result = box["result"]
    exact_count(result, run, tmp_path)
    segments_add_up(result, coordinator)
    assert len(result.episodes_by_worker) >= 4
    assert any("retired" in e for e in result.events)
    assert result.stopped_reason is None


def test_a_killed_on_policy_learner_restarts_from_the_last_checkpoint(tmp_path):
    run = ppo_run(episodes=300, checkpoint_every=60)
    coordinator = RunCoordinator(run, tmp_path)
    ckpts = tmp_path / "checkpoints"
    with in_background(coordinator) as (thread, box):
        wait_for(lambda: ckpts.exists() and any(ckpts.glob("ckpt-*.pt")))
        first = sorted(ckpts.glob("ckpt-*.pt"))[0]
        saved_updates = checkpoint.load(first)["teams"]["red"]["updates"]
        os.kill(coordinator.learner_pids["red"], signal.SIGKILL)
        thread.join(timeout=300)
    result = box["result"]
    exact_count(result, run, tmp_path)
    segments_add_up(result, coordinator)
    died = [e for e in result.events if e.startswith("learner red died")]
    assert died and "restarted from the last checkpoint" in died[0]
    assert result.updates["red"] > saved_updates
    assert result.stopped_reason is None


def test_an_on_policy_run_stops_and_resumes_from_its_folder(tmp_path):
    run = ppo_run(episodes=200, checkpoint_every=40)
    coordinator = RunCoordinator(run, tmp_path)
    with in_background(coordinator) as (thread, _):
        wait_for(lambda: coordinator.log.episodes >= 90)
        coordinator.stop()
        thread.join(timeout=300)
    latest = sorted((tmp_path / "checkpoints").glob("ckpt-*.pt"))[-1]
    payload = checkpoint.load(latest)
    assert 90 <= payload["episodes"] < 200
    assert payload["teams"]["red"]["updates"] == coordinator.updates["red"]  # the final state
    resumed = RunCoordinator(ppo_run(episodes=200, checkpoint_every=40), tmp_path)
    resumed.restore(payload)
    result = resumed.run()
    assert result.episodes == 200
    numbers = [int(r["episode"]) for r in rows(tmp_path / "metrics.csv")]
    assert numbers == list(range(1, 201))
    assert result.updates["red"] > payload["teams"]["red"]["updates"]


def test_a_league_plays_its_pool_on_every_worker_through_scaling_a_kill_and_a_resume(tmp_path):
    from agents.run_config import LeagueTeam
    from agents.trainer import LocalTrainer

    # A checkpoint of another run, to stand in the pool as a frozen member.
    LocalTrainer(ppo_run(episodes=16, checkpoint_every=0), tmp_path / "other").train()
    other = tmp_path / "other" / "checkpoints" / "ckpt-00000016.pt"
    league = LeagueTeam(
        anchors=["greedy", "random"],
        frozen=[{"checkpoint": str(other)}],
        snapshot_every=40,
        max_members=5,
        latest_share=0.2,
        anchor_share=0.3,
    )
    run = ppo_run(blue=league, episodes=360, checkpoint_every=80)
    coordinator = RunCoordinator(run, tmp_path / "run")
    with in_background(coordinator) as (thread, box):
        wait_for(lambda: coordinator.league.by_kind("snapshot"))
        coordinator.scale(2)
        wait_for(lambda: len(coordinator.worker_pids()) == 2)
        wait_for(lambda: coordinator.league.members["frozen:0"].games > 0)
        other.unlink()  # the frozen member's file vanishes mid-run: dropped, the run goes on
        wait_for(lambda: "frozen:0" not in coordinator.league.members)
        victim, pid = max(coordinator.worker_pids().items())
        os.kill(pid, signal.SIGKILL)  # its replacement builds the pool without the frozen file
        wait_for(lambda: any(f"worker {victim} died" in e for e in coordinator.events))
        thread.join(timeout=300)
    result = box["result"]
    exact_count(result, run, tmp_path / "run")
    assert result.stopped_reason is None
    book = coordinator.league
    played = {row["id"]: row["games"] for row in book.table()}
    played.update({m: d.games for m, d in book.departed.items()})
    assert sum(played.values()) == run.episodes  # every battle counted against its member
    assert played["latest"] > 0 and played["anchor:greedy"] > 0 and played["anchor:random"] > 0
    snaps = [m for m in played if m.startswith("snapshot:")]
    assert len(snaps) >= 3 and sum(played[m] for m in snaps) > 0
    assert len(book.members) - 1 <= league.max_members
    assert any("frozen:0 left" in e and "vanished" in e for e in result.events)
    kinds = [e["event"] for e in coordinator.league_events]
    assert "join" in kinds and "leave" in kinds
    status = coordinator.status().league
    assert {m["id"] for m in status["members"]} == set(book.members)
    assert sum(m["weight"] for m in status["members"]) == pytest.approx(1.0)
    # The final checkpoint holds the pool; a resumed coordinator has it exactly.
    payload = checkpoint.load(tmp_path / "run" / "checkpoints" / f"ckpt-{run.episodes:08d}.pt")
    resumed = RunCoordinator(run.model_copy(update={"episodes": 400}), tmp_path / "run")
    resumed.restore(payload)
    assert resumed.league.table() == book.table()
    assert resumed.league.playable.keys() == book.playable.keys()
