"""Schemathesis fuzzes every operation of the control plane's own OpenAPI: no server error.

The server is real (`swarm serve`, embedded Ray, SQLite).  One cheap run holds the only
active slot (``SWARM_MAX_ACTIVE_RUNS=1``), so the runs the fuzzer manages to submit wait as
pending instead of training; the server is killed at the end with everything it started.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from tests.serving import Server, small_run

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def fuzzed_server(tmp_path_factory):
    srv = Server(
        tmp_path_factory.mktemp("fuzz") / "runs", env={"SWARM_MAX_ACTIVE_RUNS": "1"}
    ).start()
    head = small_run(name="head", episodes=100_000, checkpoint_every=0)
    head["red"] = {"kind": "scripted", "name": "random"}
    head["blue"] = {"kind": "scripted", "name": "greedy"}
    head["n_battles"] = 1
    head["distributed"] = {"workers": 1, "worker_cpus": 0.01, "steps_per_call": 30}
    srv.submit(head)
    try:
        yield srv
    finally:
        srv.stop()


def test_no_request_makes_a_server_error(fuzzed_server):
    schema = schemathesis.openapi.from_url(f"{fuzzed_server.url}/openapi.json")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 14
    statuses: dict[int, int] = {}
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(
            max_examples=25,
            deadline=None,
            derandomize=True,
            suppress_health_check=list(HealthCheck),
            database=None,
        )
        def fuzz(case):
            response = case.call_and_validate(checks=[not_a_server_error], timeout=60)
            statuses[response.status_code] = statuses.get(response.status_code, 0) + 1

        fuzz()
    print("fuzz replies by status:", dict(sorted(statuses.items())))
    assert sum(statuses.values()) >= 10 * len(operations)
    assert fuzzed_server.get("/healthz").json()["status"] == "ok"
