"""A real two-node Ray cluster on this machine: `ray start --head` plus a second `ray start`.

`swarm train` joins it through RAY_ADDRESS and its rollout workers land on both nodes.  The
second node advertises one GPU (a logical resource: Ray schedules by what a node declares), so
the learner must be placed there holding it; on a machine without CUDA it then trains on the
CPU and the run's events say so.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import torch

from tests.serving import BIN, free_port, ray_cli, ray_env, stop_ray

RUN = {
    "name": "two-node",
    "scenario": {"n_red": 2, "n_blue": 2, "max_steps": 30},
    "red": {"kind": "scripted", "name": "greedy"},
    "blue": {
        "kind": "maddpg",
        "config": {"hidden": [16, 16], "batch_size": 64, "update_every": 32, "warmup_steps": 128},
    },
    "episodes": 100,
    "n_battles": 8,
    "replay": {"capacity": 20000},
    "checkpoint_every": 0,
    "distributed": {"workers": 4, "worker_cpus": 0.5, "learner_cpus": 0.5, "steps_per_call": 10},
}


@pytest.fixture(scope="module")
def two_nodes(tmp_path_factory):
    import ray

    ray.shutdown()  # this process must not hold an embedded Ray of its own
    env = ray_env()
    port = free_port()
    address = f"127.0.0.1:{port}"
    common = ["--node-ip-address", "127.0.0.1", "--disable-usage-stats"]
    try:
        ray_cli(
            "start",
            "--head",
            "--port",
            str(port),
            "--num-cpus",
            "1",
            "--include-dashboard",
            "false",
            "--resources",
            '{"head_node": 1}',
            *common,
            env=env,
        )
        ray_cli(
            "start",
            "--address",
            address,
            "--num-cpus",
            "2",
            "--num-gpus",
            "1",
            "--resources",
            '{"second_node": 1}',
            *common,
            env=env,
        )
        yield address, env
    finally:
        stop_ray(address, env)


def gpu_node(address: str) -> str:
    """The id of the cluster's node that declares a GPU."""
    import ray

    ray.init(address=address, logging_level="ERROR")
    try:
        return next(n["NodeID"] for n in ray.nodes() if n["Alive"] and n["Resources"].get("GPU"))
    finally:
        ray.shutdown()


def test_swarm_train_joins_the_cluster_and_spreads_workers_over_both_nodes(two_nodes, tmp_path):
    address, env = two_nodes
    # Its address file is in the cluster's own RAY_TMPDIR, where a plain ray.init() in another
    # xdist lane does not look (tests/conftest.py), and not in the machine's /tmp/ray.
    private = Path(env["RAY_TMPDIR"]) / "ray" / "ray_current_cluster"
    assert private.read_text().strip().endswith(address.rsplit(":", 1)[1])
    shared = Path("/tmp/ray/ray_current_cluster")
    assert not shared.exists() or not shared.read_text().strip().endswith(address.rsplit(":", 1)[1])
    cfg = tmp_path / "run.json"
    cfg.write_text(json.dumps(RUN))
    out = tmp_path / "run"
    proc = subprocess.run(
        [str(BIN / "swarm"), "train", "--config", str(cfg), "--out", str(out), "--quiet"],
        env={**env, "RAY_ADDRESS": address},
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Connected to Ray cluster" in proc.stderr  # joined, did not start its own
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 100
    assert sum(summary["episodes_by_worker"].values()) == 100
    nodes = set(summary["worker_nodes"].values())
    assert len(nodes) == 2, summary["worker_nodes"]
    throughput = (out / "throughput.csv").read_text().splitlines()
    assert len(throughput) >= 2

    # The learner asked for the cluster's GPU and was placed on the node that has it.
    placed = summary["learner_placement"]["blue"]
    assert placed["gpus"] == 1.0 and placed["gpu_ids"] == ["0"], placed
    assert placed["node_id"] == gpu_node(address)
    if torch.cuda.is_available():
        assert placed["device"].startswith("cuda")
    else:  # a GPU slot without CUDA behind it: the CPU, and the run says why
        assert placed["device"] == "cpu"
        assert any("torch sees no CUDA device" in e for e in summary["events"]), summary["events"]
