"""A control plane on a real Ray cluster (`ray start --head`) dies and comes back: its run
kept training on Ray, is reattached, keeps reporting, and ends with an exact history."""

from __future__ import annotations

import pytest

from tests.postgres import DATABASES, new_database
from tests.serving import Server, log_texts, ray_env, sigkill, small_run, start_head, stop_ray

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    import ray

    ray.shutdown()
    address = start_head(2, ray_env())
    try:
        yield address
    finally:
        stop_ray(address)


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
