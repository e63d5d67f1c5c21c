"""Smoke test of benchmarks/: tiny budgets, report structure only (speed is never asserted)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from benchmarks import bench_env
from benchmarks import run as bench_run


@pytest.fixture(scope="module", autouse=True)
def ray_stops_with_the_module():
    """Reports that start a local Ray (bench_onpolicy, bench_ray) leave it running, as a
    benchmark's own process may; this module stops it for the next one in its lane."""
    yield
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


ROW_KEYS = {"id", "label", "batch", "agents", "calls", "agent_steps", "seconds"}
ROW_KEYS |= {"agent_steps_per_s", "config"}


def check_rows(report: dict, ids: list[str]) -> None:
    assert [r["id"] for r in report["rows"]] == ids
    for row in report["rows"]:
        assert set(row) == ROW_KEYS
        assert row["calls"] >= 1 and row["agent_steps"] >= 1 and row["seconds"] > 0
        assert row["agent_steps"] <= row["calls"] * row["batch"] * row["agents"]
        if row["id"].startswith("core_"):
            assert row["agent_steps"] == row["calls"] * row["batch"] * row["agents"]


def test_core_and_adapter_report() -> None:
    report = bench_env.run(seconds=0.2, warmup=0.05, peers=False)
    ids = ["core_b1", "core_b64", "core_b1024", "core_mixed_b1024", "adapter", "adapter_sampled"]
    check_rows(report, ids)
    assert {"nproc", "cpu_model", "python", "numpy", "torch"} <= set(report["machine"])
    assert isinstance(report["tune_allocator"]["used"], bool)
    assert [q["name"] for q in report["ratios"]] == [q.name for q in bench_env.RATIOS]
    for q in report["ratios"]:  # without peers only the ratio between two core rows is there
        own = q["denominator"].startswith("core")
        assert (q["value"] is not None) == own and (q["verdict"] == "n/a") != own
        assert q["verdict"] in ("n/a", "info") if q["target"] is None else q["verdict"] != "info"
    assert report["missing"] == []
    json.dumps(report)  # JSON-ready as it is
    text = bench_env.format_report(report)
    assert all(r["label"] in text for r in report["rows"]) and "n/a" in text


def test_peer_ratios() -> None:
    pytest.importorskip("mpe2")
    pytest.importorskip("vmas")
    report = bench_env.run(seconds=0.2, warmup=0.05, core_batches=(1024,))
    ids = ["core_b1024", "core_mixed_b1024", "adapter", "mpe", "adapter_sampled", "mpe_sampled"]
    check_rows(report, [*ids, "vmas"])
    for q in report["ratios"]:
        bars = ("info",) if q["target"] is None else ("PASS", "FAIL")  # the mixed swarm: info
        assert q["value"] > 0 and q["verdict"] in bars


def test_missing_peers_message(monkeypatch, capsys, tmp_path) -> None:
    monkeypatch.setitem(sys.modules, "mpe2", None)  # makes `import mpe2` fail
    monkeypatch.setitem(sys.modules, "vmas", None)
    out = tmp_path / "bench.json"
    assert (
        bench_run.main(["--seconds", "0.05", "--warmup", "0", "--only", "env", "--json", str(out)])
        == 0
    )
    captured = capsys.readouterr()
    assert "make bench" in captured.err
    report = json.loads(out.read_text())["env"]
    assert len(report["missing"]) == 2 and all("make bench" in m for m in report["missing"])
    assert "adapter" in [r["id"] for r in report["rows"]]


@pytest.mark.slow
def test_api_benchmark_report() -> None:
    """On PostgreSQL (the server the benchmark starts; SQLite differs only in the URL)."""
    from benchmarks import bench_api
    from tests.postgres import require

    require()
    both = bench_api.run_databases(
        ["postgresql"], seconds=2.0, warmup=0.0, clients=4, rounds=2, min_episodes=1
    )
    (report,) = both["runs"]
    assert report["database"] == "postgresql"
    assert set(report["loads"]) == {"poll_whole", "poll_ranges", "flood_whole", "flood_ranges"}
    for load in report["loads"].values():
        assert load["requests"] == 8 and load["errors"] == 0
        assert load["latency_ms"]["p50"] > 0 and load["reply_bytes"] > 0
    assert report["reply_build"]["items"] > 0 and report["reply_build"]["ratio"] > 0
    rate = report["store_rate"]
    assert rate["episodes"] > 0 and rate["stored_per_s"] > 0 and rate["ratio"] > 0
    text = bench_api.format_comparison(both)
    assert "on postgresql" in text and "SSE" in text and "reply build" in text
    assert "poller store rate" in text


@pytest.mark.slow
def test_crossplay_benchmark_report() -> None:
    from benchmarks import bench_crossplay

    report = bench_crossplay.run(episodes=2, n_policies=3)
    assert report["pairs"] == 3 and report["battles"] == 12
    assert report["same_results"] is True  # Ray tasks and the sequential peer agree
    assert report["ray_s"] > 0 and report["sequential_s"] > 0
    assert "cross-play of 3 policies" in bench_crossplay.format_report(report)


def test_rollout_report_measures_each_teacher_against_the_plain_rollout() -> None:
    from benchmarks import bench_rollout

    report = bench_rollout.run(seconds=0.05, warmup=0.0, battles=4, repeats=1)
    teachers = ["greedy", "tactical", "tactical, decayed"]
    assert [r["teacher"] for r in report["rows"]] == ["none", *teachers]
    assert all(r["steps_per_s"] > 0 and r["battles"] == 4 for r in report["rows"])
    assert [q["teacher"] for q in report["ratios"]] == teachers
    assert all(q["vs_plain"] > 0 for q in report["ratios"])
    json.dumps(report)
    text = bench_rollout.format_report(report)
    assert "tactical" in text and "x the steps per second" in text
    # The teacher's labels are really computed in the measured loop.
    assert bench_rollout.runner("greedy", 2).teaching and not bench_rollout.runner(None, 2).teaching
    # ... and not once the weight has decayed: the transitions carry no labels.
    decayed = bench_rollout.runner("tactical, decayed", 2)
    decayed.step()
    assert decayed.pending is not None and np.isnan(decayed.pending["teacher"][:, :5]).all()


@pytest.mark.slow
def test_onpolicy_pipeline_report_beside_the_paper_pipeline() -> None:
    from benchmarks import bench_onpolicy

    # Every row at its shortest budget, two episodes per battle (bench_onpolicy._budget).
    report = bench_onpolicy.run(seconds=0.01, battles=16)
    names = [r["pipeline"] for r in report["rows"]]
    assert names == [
        "paper-maddpg",
        "mappo-vs-greedy",
        "mappo-vs-greedy, network=slots, slot_width=32",
        "mappo-vs-tactical",
        "mappo-vs-greedy, single process",
    ]
    for row in report["rows"]:
        assert row["env_steps"] > 0 and row["env_steps_per_s"] > 0
    ray_row = report["rows"][1]
    assert set(ray_row["worker_shares"]) == {"inference", "scripted", "simulation", "transfer"}
    assert 0.0 < sum(ray_row["worker_shares"].values()) <= 1.0 + 1e-6
    assert set(ray_row["learner_shares"]) == {"red"} and ray_row["segments"]["red"]["consumed"] > 0
    assert report["mappo_vs_paper_maddpg"] == pytest.approx(
        ray_row["env_steps_per_s"] / report["rows"][0]["env_steps_per_s"]
    )
    assert report["mappo_slots_vs_paper_maddpg"] == pytest.approx(
        report["rows"][2]["env_steps_per_s"] / report["rows"][0]["env_steps_per_s"]
    )
    assert report["mappo_tactical_vs_paper_maddpg"] == pytest.approx(
        report["rows"][3]["env_steps_per_s"] / report["rows"][0]["env_steps_per_s"]
    )
    json.dumps(report)
    assert "limited by" in bench_onpolicy.format_report(report)


def test_ray_sampling_row_reads_the_typed_learner_result() -> None:
    """bench_ray's sampling row at a tiny budget: it read the learner actor's reply as a dict
    for a while after the replies became dataclasses (mypy now checks benchmarks/ too)."""
    from benchmarks import bench_ray
    from services.runtime.ray_runtime import ensure_ray

    ensure_ray()
    rates = bench_ray.sampling(0.05, lambda m: None, transitions=1024)
    assert set(rates) == {"in_process", "ray", "ray_pushing"}
    assert all(v > 0 for v in rates.values())


def test_the_limit_counts_a_worker_blocked_in_the_rate_limiter_as_waiting() -> None:
    from benchmarks.bench_onpolicy import _limit

    shares = {"inference": 0.09, "scripted": 0.0, "simulation": 0.14, "transfer": 0.76}
    row = {"worker_busy": 0.98, "worker_shares": shares, "learner_shares": {"red": {"update": 0.9}}}
    assert _limit(row) == "learner update (90% busy)"  # paper-maddpg's: its learners bind it
    row["worker_shares"] = {**shares, "transfer": 0.01}
    assert _limit(row).startswith("rollout workers (97% working")
    assert _limit({**row, "learner_shares": {}}) == "one process (all in series)"


def test_league_rollout_report_beside_one_fixed_opponent() -> None:
    from benchmarks import bench_league

    report = bench_league.run(seconds=0.6, warmup=0.1, n_battles=16, rounds=2)
    assert [r["id"] for r in report["rows"]] == list(bench_league.ROWS)
    assert all(r["env_steps"] > 0 and r["env_steps_per_s"] > 0 for r in report["rows"])
    league = next(r for r in report["rows"] if r["id"] == "league16")
    assert league["shares"]["scripted"] > 0  # the anchors and snapshots acted
    assert set(report["costs"]) == {f"league16 vs {row}" for row in bench_league.FIXED}
    assert "15% bar" in bench_league.format_report(report)
    # The pool's cost, not the preset's teacher: red computes no tactical labels in any row.
    for row in bench_league.ROWS:
        assert bench_league._runner(row, 4).teams["red"].teacher is None
    tactical = bench_league._runner("fixed-tactical", 4).teams["blue"]
    assert tactical.policy is not None and tactical.policy.name == "tactical"


def test_scale_report() -> None:
    from benchmarks import bench_scale

    report = bench_scale.run(seconds=0.1, warmup=0.0)
    ids = [r["id"] for r in report["rows"]]
    assert ids[:3] == ["core_20v20", "core_64v64_k8", "core_64v64"]
    for row in report["rows"]:
        assert row["agent_steps"] == row["calls"] * row["batch"] * row["agents"]
    assert {r["id"]: r["agents"] for r in report["rows"]}["core_64v64_k8"] == 128
    (ratio,) = report["ratios"]
    assert (ratio["value"] is None) == ("vmas_64v64" not in ids)
    assert "core 64v64 k=8" in bench_scale.format_report(report)


def test_ppo_update_report() -> None:
    from benchmarks import bench_ppo

    report = bench_ppo.run(seconds=0.0, battles=8)
    assert [r["network"] for r in report["rows"]] == list(bench_ppo.NETWORKS)
    for r in report["rows"]:
        assert r["update_s"] > 0 and r["explore_ms"] > 0
        assert r["learner_bound_steps_per_s"] == pytest.approx(8 * 32 / r["update_s"])
    assert report["config"] == {"battles": 8, "segment_steps": 32, "seconds": 0.0}
    assert report["value_per_uav_vs_per_battle"] > 0
    json.dumps(report)
    text = bench_ppo.format_report(report)
    assert all(name in text for name in bench_ppo.NETWORKS) and "per UAV / per battle" in text


def test_types_cost_report() -> None:
    import subprocess

    from benchmarks import bench_types_cost as bt

    known = subprocess.run(["git", "-C", str(bt.ROOT), "cat-file", "-e", f"{bt.TYPES}^{{commit}}"])
    if known.returncode != 0:
        pytest.skip(f"a clone without commit {bt.TYPES} (shallow?): nothing to compare against")
    report = bt.run(seconds=0.05, warmup=0.0, batch=8, repeats=1)
    assert set(report["agent_steps_per_s"]) == {"before", "types", "now"}
    assert all(v > 0 for v in report["agent_steps_per_s"].values())
    rates = report["agent_steps_per_s"]
    assert report["types_vs_before"] == pytest.approx(rates["types"] / rates["before"])
    json.dumps(report)
    assert "types / before" in bt.format_report(report)
