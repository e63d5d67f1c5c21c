"""A control plane on a real Ray cluster (`ray start --head`) dies and comes back: its run
kept training on Ray, is reattached, keeps reporting, and ends with an exact history."""

from __future__ import annotations

import time

import pytest

from tests.postgres import DATABASES, new_database
from tests.serving import Server, log_texts, ray_env, sigkill, small_run, start_head, stop_ray

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    import ray

    ray.shutdown()
    env = ray_env()
    address = start_head(2, env)
    try:
        yield address
    finally:
        stop_ray(address, env)


@pytest.mark.parametrize("database", DATABASES)
def test_a_run_outlives_its_control_plane_and_is_reattached(cluster, database, request, tmp_path):
    url = None if database == "sqlite" else new_database(request, database, tmp_path)
    server = Server(tmp_path / "runs", ray_address=cluster, database_url=url).start()
    try:
        run = server.submit(small_run(name="outlives", episodes=300, checkpoint_every=0))
        server.wait_for(run["id"], lambda r: r["progress"]["episodes"] >= 20)
        sigkill(server)  # no shutdown at all: the run's host lives on in the cluster
        server.start()
        seen = server.run(run["id"])
        assert seen["state"] == "running"
        later = server.wait_for(
            run["id"], lambda r: r["progress"]["episodes"] > seen["progress"]["episodes"]
        )
        assert later["state"] == "running"
        done = server.wait_for(run["id"], lambda r: r["state"] == "succeeded", timeout=300)
        assert done["progress"]["episodes"] == 300
        m = server.get(f"/runs/{run['id']}/metrics", params={"name": "env_steps"}).json()
        assert m["episodes"]["episode"] == list(range(1, 301))  # none lost, none twice
        logs = log_texts(server, run["id"])
        assert any("reattached" in t for t in logs), logs
        assert not any("resumed" in t for t in logs), logs
    finally:
        server.stop()


def test_two_replicas_on_one_database_and_the_poller_killed_mid_run(cluster, request, tmp_path):
    """Two `swarm serve` on one PostgreSQL database and one Ray cluster: both answer reads,
    exactly one polls the hosts; SIGKILL it mid-run and the other polls within 10 s, and the
    stored history is exactly 1..N."""
    url = new_database(request, "postgresql", tmp_path)
    data_dir = tmp_path / "runs"
    first = Server(data_dir, ray_address=cluster, database_url=url).start()
    second = Server(data_dir, ray_address=cluster, database_url=url).start()
    try:
        assert first.get("/healthz").json()["polls"] is True
        assert second.get("/healthz").json()["polls"] is False
        # Submitted through the replica that does not poll; the poller admits it.
        run = second.submit(small_run(name="replicas", episodes=400, checkpoint_every=0))
        rid = run["id"]
        second.wait_for(rid, lambda r: r["progress"]["episodes"] >= 20, timeout=240)
        # Both answer reads, the follower from what the poller stored.
        seen = second.get(f"/runs/{rid}/metrics", params={"name": "env_steps"}).json()
        assert seen["episodes"]["episode"] == list(range(1, len(seen["episodes"]["episode"]) + 1))
        assert first.get(f"/runs/{rid}").json()["state"] == "running"
        # The follower finds the host by name to scale it.
        assert second.post(f"/runs/{rid}/scale", json={"workers": 1}).status_code == 202
        sigkill(first)
        killed = time.monotonic()
        while not second.get("/healthz").json()["polls"]:
            assert time.monotonic() - killed < 10, "the second replica did not take over in 10 s"
            time.sleep(0.1)
        took = time.monotonic() - killed
        before = second.run(rid)["progress"]["episodes"]
        later = second.wait_for(rid, lambda r: r["progress"]["episodes"] > before, timeout=60)
        assert later["state"] == "running"
        done = second.wait_for(rid, lambda r: r["state"] == "succeeded", timeout=300)
        assert done["progress"]["episodes"] == 400
        m = second.get(f"/runs/{rid}/metrics", params={"name": "env_steps"}).json()
        assert m["episodes"]["episode"] == list(range(1, 401))  # none lost, none twice
        logs = log_texts(second, rid)
        took_over = "the polling replica is gone, another took over: reattached to the running run"
        assert took_over in logs, logs
        assert not any("restarted" in t for t in logs), logs  # a takeover, not a restart
        assert not any("resumed" in t for t in logs), logs
        print(f"the second replica polled {took:.1f} s after the first was killed")
    finally:
        first.stop()
        second.stop()
