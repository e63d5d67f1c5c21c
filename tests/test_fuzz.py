"""Schemathesis holds the control plane to its own OpenAPI, with every check it has.

The server is real (`swarm serve`, embedded Ray, SQLite), with admission paused
(``SWARM_MAX_ACTIVE_RUNS=0``), so the runs the fuzzer manages to submit wait as pending
instead of training (a run holding the only slot, as before, trained flat out beside the fuzz,
and a fuzzed stop could free its slot for a fuzzed run).  Its evaluations and cross-plays each
ask Ray for more CPUs than the embedded Ray has (``SWARM_EVAL_CPUS``), so they stay queued
as running jobs instead of playing up to 10,000 fuzzed battles each; their finished replies
are checked by tests/test_control_plane.py.  The server is stopped at the end with
everything it started.

``schemathesis run --checks all`` runs the four phases (the schema's examples, coverage of
each field's edges, random fuzzing, and stateful sequences that follow the ``Location`` of
what a POST made): no server error, and no status, content type, header or body that the
schema does not declare; schema-valid requests accepted, schema-invalid ones refused (where
422 may also answer a schema-valid request, ``tests/schemathesis.toml`` says why).  A
server with a token is fuzzed the same way, with its token: there, the secured routes must
refuse a request without it (schemathesis' ``ignored_auth``).

The event stream of a run is left out of the CLI's phases: it answers a live run for as long
as the run goes, which a fuzzer reading whole bodies would wait out; its unknown-run replies
are fuzzed per case below, with every check too.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from tests.serving import Server

pytestmark = pytest.mark.slow

TOKEN = "fuzz-token-0123456789"
EVENTS = "/runs/{run_id}/events"
QUEUED_JOB_CPUS = 64  # above the embedded Ray's CPUs (os.cpu_count()); more cores run them


def fuzzed_server(folder: Path, token: str | None = None) -> Server:
    """A server that starts no work: runs wait as pending, jobs stay queued on Ray."""
    env = {"SWARM_MAX_ACTIVE_RUNS": "0", "SWARM_EVAL_CPUS": str(QUEUED_JOB_CPUS)}
    return Server(folder / "runs", token=token, env=env).start()


def schemathesis_run(
    srv: Server, report: Path, max_examples: int
) -> subprocess.CompletedProcess[str]:
    """``schemathesis run`` with every check and phase against the server; its JUnit report."""
    cli = Path(sys.executable).with_name("schemathesis")
    cmd = [
        str(cli),
        "--config-file",
        str(Path(__file__).with_name("schemathesis.toml")),
        "run",
        f"{srv.url}/openapi.json",
        "--checks",
        "all",
        "--phases",
        "examples,coverage,fuzzing,stateful",
        "--max-examples",
        str(max_examples),
        "--seed",
        "20261221",
        "--workers",
        "1",
        "--request-timeout",
        "60",
        "--suppress-health-check",
        "all",
        "--exclude-path",
        EVENTS,
        "--report",
        "junit",
        "--report-junit-path",
        str(report),
    ]
    for name, value in srv.headers.items():
        cmd += ["--header", f"{name}: {value}"]
    # run in the test's folder: schemathesis keeps its cache (.schemathesis/) where it runs
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=900, check=False, cwd=report.parent
    )


def junit_totals(report: Path) -> tuple[int, int]:
    """(operations tested, operations failed or errored) from schemathesis' JUnit report."""
    import xml.etree.ElementTree as ET

    root = ET.parse(report).getroot()
    cases = root.iter("testcase")
    tested = failed = 0
    for case in cases:
        tested += 1
        failed += any(child.tag in ("failure", "error") for child in case)
    return tested, failed


@pytest.mark.parametrize("token", [None, TOKEN], ids=["tokenless", "token"])
def test_every_check_passes_against_the_live_server(tmp_path, token):
    srv = fuzzed_server(tmp_path, token)
    try:
        report = tmp_path / "junit.xml"
        done = schemathesis_run(srv, report, max_examples=25 if token is None else 10)
        tested, failed = junit_totals(report)
        schema = srv.get("/openapi.json").json()
        operations = sum(len(ops) for ops in schema["paths"].values())
        secured = [
            op for ops in schema["paths"].values() for op in ops.values() if "security" in op
        ]
        assert (len(secured) == 5) == (token is not None), "secured exactly when a token is set"
        assert done.returncode == 0 and failed == 0, done.stdout[-20_000:] + done.stderr[-3000:]
        assert tested >= operations - 1  # every operation but the event stream
        assert srv.get("/healthz").json()["status"] == "ok"
        runs = srv.get("/runs", params={"limit": 1000}).json()["data"]
        assert runs, "the fuzzer submitted runs"
        assert {r["state"] for r in runs} <= {"pending", "stopped"}  # admission paused
    finally:
        srv.stop()


def test_the_event_stream_replies_as_documented(tmp_path):
    srv = fuzzed_server(tmp_path)
    try:
        schema = schemathesis.openapi.from_url(f"{srv.url}/openapi.json")
        (operation,) = [
            result.ok() for result in schema.get_all_operations() if result.ok().path == EVENTS
        ]
        statuses: dict[int, int] = {}

        @given(case=operation.as_strategy())
        @settings(
            max_examples=25,
            deadline=None,
            derandomize=True,
            suppress_health_check=list(HealthCheck),
            database=None,
        )
        def fuzz(case):
            response = case.call_and_validate(timeout=60)  # every check the schema allows
            statuses[response.status_code] = statuses.get(response.status_code, 0) + 1

        fuzz()
        print("event-stream replies by status:", json.dumps(statuses))
        assert sum(statuses.values()) >= 10
    finally:
        srv.stop()
