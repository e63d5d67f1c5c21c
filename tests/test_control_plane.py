"""The control plane end to end on loopback: a real `swarm serve` (embedded Ray), once on a
SQLite file and once on a PostgreSQL server (tests.postgres).

Submit a run, watch its metrics grow over SSE, scale it, stop it; bad input, the token and
the path checks; evaluations; Prometheus; the CLI client; and a restart that loses nothing.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sqlite3
import time

import httpx
import psycopg
import pytest
from prometheus_client.parser import text_string_to_metric_families
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from services.cli import main as swarm
from tests.postgres import DATABASES, new_database
from tests.serving import Server, log_texts, small_run, sse_events

pytestmark = pytest.mark.slow
TOKEN = "test-token-123"


@pytest.fixture(scope="module", params=DATABASES)
def server(request, tmp_path_factory):
    # The server logs JSON lines (SWARM_LOG_FORMAT), read back by the failed-run test.
    data_dir = tmp_path_factory.mktemp("cp") / "runs"
    url = None if request.param == "sqlite" else new_database(request, "postgresql", data_dir)
    env = {"SWARM_LOG_FORMAT": "json"}
    srv = Server(data_dir, token=TOKEN, env=env, database_url=url).start()
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def trained(server):
    """A run that trains while the tests of this module look at it."""
    return server.submit(small_run(name="watched", episodes=100_000), submission_id="watch-1")


def detail_text(r: httpx.Response) -> str:
    return json.dumps(r.json()["detail"])


def first_checkpoint(server: Server, run_id: str, timeout: float = 240) -> None:
    """Wait until the run has saved a checkpoint (alone, under pytest -k, it may not yet)."""
    deadline = time.monotonic() + timeout
    while not server.get(f"/runs/{run_id}/checkpoints").json()["data"]:
        assert time.monotonic() < deadline, f"run {run_id} saved no checkpoint"
        time.sleep(1)


@pytest.fixture(scope="module")
def ended(server):
    """A run of its own that has been stopped (the tests of an ended run need no other)."""
    run = server.submit(small_run(name="ended", episodes=100_000))
    server.wait_for(run["id"], lambda x: x["progress"]["episodes"] >= 1)
    assert server.post(f"/runs/{run['id']}/stop").status_code == 202
    return server.wait_for(run["id"], lambda x: x["state"] == "stopped", timeout=120)


def test_health_openapi_and_database(server):
    h = server.get("/healthz").json()
    assert h["status"] == "ok" and h["ray"] is True
    db = server.data_dir / "swarm.db"
    if server.database_url is None:  # the default: SQLite in the data folder, WAL
        assert h["database"] == "wal" and db.is_file()
        assert sqlite3.connect(db).execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    else:
        assert h["database"] == "postgresql" and not db.exists()
        with psycopg.connect(server.database_url) as conn:
            assert conn.execute("SELECT version_num FROM alembic_version").fetchone()
    spec = server.get("/openapi.json").json()
    # The request body embeds the trainer's RunConfig: the API schema is the trainer's schema.
    create = spec["components"]["schemas"]["RunCreate"]["properties"]["config"]
    assert create["$ref"].endswith("/RunConfig")  # one of config and preset, never null
    assert "distributed" in spec["components"]["schemas"]["RunConfig"]["properties"]


def test_submit_is_idempotent_with_a_location(server, trained):
    again = server.post(
        "/runs",
        json={"config": small_run(name="watched", episodes=100_000), "submission_id": "watch-1"},
    )
    assert again.status_code == 200 and again.json()["id"] == trained["id"]
    assert again.headers["location"] == f"/runs/{trained['id']}"
    other = server.post(
        "/runs", json={"config": small_run(name="other"), "submission_id": "watch-1"}
    )
    assert other.status_code == 409 and "another config" in other.json()["detail"]
    page = server.get("/runs", params={"state": ["running", "pending"]}).json()
    assert trained["id"] in [r["id"] for r in page["data"]]


def test_metrics_grow_over_server_sent_events(server, trained):
    url = f"{server.url}/runs/{trained['id']}/events"
    events = sse_events(url, until=lambda ev: sum(e[1] == "episode" for e in ev) >= 12)
    episodes = [d for _, kind, d in events if kind == "episode"]
    assert len(episodes) >= 12
    assert [e["episode"] for e in episodes] == list(range(1, len(episodes) + 1))
    ids = [i for i, _, _ in events]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    first = episodes[0]
    assert 0.0 <= first["red_win_rate"] <= 1.0 and "red_mean_reward" in first
    # Resume with Last-Event-ID: the stream goes on right after that id.
    k = ids[len(ids) // 2]
    resumed = sse_events(url, headers={"Last-Event-ID": str(k)}, until=lambda ev: len(ev) >= 3)
    assert resumed[0][0] == k + 1
    assert resumed[0][2] == next(d for i, _, d in events if i == k + 1)
    # The history endpoint has the same episodes, filterable by name and episode range.
    m = server.get(
        f"/runs/{trained['id']}/metrics",
        params={"name": "red_win_rate,blue_mean_reward", "start": 3, "end": 7},
    ).json()
    assert m["episodes"]["episode"] == [3, 4, 5, 6, 7]
    assert set(m["episodes"]) == {"episode", "red_win_rate", "blue_mean_reward"}
    assert m["episodes"]["red_win_rate"] == [episodes[i]["red_win_rate"] for i in range(2, 7)]
    full = server.get(f"/runs/{trained['id']}/metrics").json()
    assert {"policy_lag_p95", "env_steps_per_s", "red_samples_per_insert"} <= set(
        full["throughput"]
    )
    assert {"red_alpha", "blue_noise_std", "red_critic_loss", "draw_rate"} <= set(full["episodes"])
    states = [x["state"] for x in full["logs"] if x["kind"] == "state"]
    assert states[:2] == ["pending", "running"]
    assert all(0 < t < time.time() + 1 for t in full["episodes"]["reported_at"])


def test_scale_while_training(server, trained):
    r = server.post(f"/runs/{trained['id']}/scale", json={"workers": 2})
    assert r.status_code == 202, r.text
    run = server.wait_for(trained["id"], lambda x: x["progress"]["workers"] == 2)
    assert run["progress"]["target_workers"] == 2
    too_many = server.post(f"/runs/{trained['id']}/scale", json={"workers": 64})
    assert too_many.status_code == 422
    assert too_many.json()["detail"][0]["loc"] == ["body", "workers"]
    assert "between 1 and" in detail_text(too_many)
    zero = server.post(f"/runs/{trained['id']}/scale", json={"workers": 0})
    assert zero.status_code == 422 and "workers" in detail_text(zero)
    r = server.post(f"/runs/{trained['id']}/scale", json={"workers": 1})
    assert r.status_code == 202
    server.wait_for(trained["id"], lambda x: x["progress"]["workers"] == 1)


def test_prometheus_metrics(server, trained):
    server.wait_for(trained["id"], lambda x: x["progress"]["episodes"] > 0)
    text = server.get("/metrics").text
    families = {f.name: f for f in text_string_to_metric_families(text)}
    win = [s for s in families["swarm_run_win_rate"].samples if s.labels["run"] == trained["id"]]
    assert {s.labels["team"] for s in win} == {"red", "blue", "draw"}
    assert all(0.0 <= s.value <= 1.0 for s in win)
    assert families["swarm_run_episodes"].type == "counter"
    assert any(s.name == "swarm_run_episodes_total" for s in families["swarm_run_episodes"].samples)
    running = [s for s in families["swarm_runs"].samples if s.labels["state"] == "running"]
    assert running[0].value >= 1
    assert "episode=" not in text


def test_changes_need_the_token(server, trained):
    for path, body in (
        ("/runs", {"config": small_run()}),
        (f"/runs/{trained['id']}/stop", None),
        (f"/runs/{trained['id']}/scale", {"workers": 1}),
        ("/evaluations", {"policy_a": {"kind": "scripted"}, "policy_b": {"kind": "scripted"}}),
    ):
        r = server.post(path, json=body, auth=False)
        assert r.status_code == 401, (path, r.text)
        wrong = server.post(path, json=body, auth=False, headers={"Authorization": "Bearer nope"})
        assert wrong.status_code == 401
    assert server.get("/runs").status_code == 200  # reading needs no token
    assert server.run(trained["id"])["state"] == "running"


def test_bad_input_names_the_field_and_range(server):
    cases = [
        (small_run(scenario={"n_red": 0, "n_blue": 2}), "n_red", "between 1 and"),
        ({**small_run(), "red": {"kind": "qmix"}}, "kind", "'maddpg', 'masac'"),
        (small_run(workers=40), "workers", "between 1 and"),
        (small_run(episodes=0), "episodes", "between 1 and"),
        ({**small_run(), "bogus": 1}, "bogus", "Extra inputs"),
        (
            {**small_run(), "red": {"kind": "frozen", "checkpoint": "/etc/passwd"}},
            "checkpoint",
            "inside the server's runs folder",
        ),
        (
            {**small_run(), "red": {"kind": "frozen", "checkpoint": "../../x/ckpt-00000001.pt"}},
            "checkpoint",
            "inside the server's runs folder",
        ),
    ]
    before = server.get("/runs").json()["count"]
    for config, field, words in cases:
        r = server.post("/runs", json={"config": config})
        assert r.status_code == 422, (field, r.text)
        text = detail_text(r)
        assert field in text and words in text, text
    r = server.post("/runs", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert server.get("/runs").json()["count"] == before  # nothing stored
    for method, path in (
        ("GET", "/runs/nosuchrun"),
        ("GET", "/runs/nosuchrun/metrics"),
        ("GET", "/runs/nosuchrun/events"),
        ("GET", "/runs/nosuchrun/checkpoints"),
        ("POST", "/runs/nosuchrun/stop"),
        ("GET", "/evaluations/nosuch"),
    ):
        r = httpx.request(method, server.url + path, headers=server.headers, timeout=30)
        assert r.status_code == 404 and "not found" in r.text, (path, r.text)
    assert server.get("/runs", params={"limit": 0}).status_code == 422
    assert server.get("/runs", params={"state": "sleeping"}).status_code == 422


def test_metric_filters_are_checked(server, trained):
    r = server.get(f"/runs/{trained['id']}/metrics", params={"name": "win"})
    assert r.status_code == 422 and "unknown metric 'win'" in detail_text(r)
    r = server.get(f"/runs/{trained['id']}/metrics", params={"start": 9, "end": 3})
    assert r.status_code == 422 and "start" in detail_text(r)


def test_stop_then_files_and_replays(server, trained):
    server.wait_for(trained["id"], lambda x: x["progress"]["episodes"] >= 45, timeout=240)
    r = server.post(f"/runs/{trained['id']}/stop")
    assert r.status_code == 202
    run = server.wait_for(trained["id"], lambda x: x["state"] == "stopped", timeout=120)
    assert run["ended_at"] is not None
    assert server.post(f"/runs/{trained['id']}/stop").status_code == 409
    assert server.post(f"/runs/{trained['id']}/scale", json={"workers": 1}).status_code == 409
    ckpts = server.get(f"/runs/{trained['id']}/checkpoints").json()["data"]
    assert ckpts and ckpts[0]["name"].startswith("ckpt-")
    got = server.get(ckpts[0]["url"])
    on_disk = server.data_dir / trained["id"] / "checkpoints" / ckpts[0]["name"]
    assert got.status_code == 200 and got.content == on_disk.read_bytes()
    # A run through the server writes its TensorBoard curves into its folder too.
    curves = EventAccumulator(str(server.data_dir / trained["id"] / "tensorboard")).Reload()
    assert {"win_rate/red", "throughput/env_steps_per_s"} <= set(curves.Tags()["scalars"])
    # Downloads never leave the run's folder.
    for name in ("..%2F..%2Fswarm.db", "%2E%2E%2Fconfig.json", "ckpt-99999999.pt", "config.json"):
        r = server.get(f"/runs/{trained['id']}/checkpoints/{name}")
        assert r.status_code == 404, (name, r.status_code)
    listed = server.get(f"/runs/{trained['id']}/replays").json()
    n = listed["episodes"][0]
    rj = server.get(f"/runs/{trained['id']}/replays/{n}", params={"format": "json"})
    assert rj.status_code == 200
    replay = rj.json()
    assert replay["n_red"] == 2 and len(replay["pos"]) == replay["steps"] + 1
    acmi = server.get(f"/runs/{trained['id']}/replays/{n}")
    assert acmi.status_code == 200 and acmi.text.startswith("FileType=text/acmi/tacview")
    gif = server.get(f"/runs/{trained['id']}/replays/{n}", params={"format": "gif"})
    assert gif.status_code == 200 and gif.content[:6] in (b"GIF87a", b"GIF89a")
    assert server.get(f"/runs/{trained['id']}/replays/3").status_code == 404
    bad = server.get(f"/runs/{trained['id']}/replays/{n}", params={"format": "exe"})
    # the schema's enum refuses it, naming the field and the values it takes
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "format"]
    assert "'acmi', 'gif' or 'json'" in detail_text(bad)


def test_evaluations(server, trained):
    scripted = server.post(
        "/evaluations",
        json={
            "policy_a": {"kind": "scripted", "name": "greedy"},
            "policy_b": {"kind": "scripted", "name": "random"},
            "episodes": 10,
            "seeds": [0, 1],
            "scenario": {"n_red": 2, "n_blue": 2, "max_steps": 30},
        },
    )
    assert scripted.status_code == 202, scripted.text
    assert scripted.headers["location"] == f"/evaluations/{scripted.json()['id']}"
    first_checkpoint(server, trained["id"])
    trained_vs = server.post(
        "/evaluations",
        json={
            "policy_a": {"kind": "checkpoint", "run_id": trained["id"], "team": "blue"},
            "policy_b": {"kind": "scripted", "name": "random"},
            "episodes": 10,
        },
    )
    assert trained_vs.status_code == 202, trained_vs.text
    for ev in (scripted.json(), trained_vs.json()):
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            got = server.get(f"/evaluations/{ev['id']}").json()
            if got["state"] != "running":
                break
            time.sleep(0.5)
        assert got["state"] == "succeeded", got
        total = got["result"]["total"]
        assert total["wins"] + total["draws"] + total["losses"] == got["request"][
            "episodes"
        ] * 2 * len(got["request"]["seeds"])
        lo, hi = total["win_rate_ci95"]
        assert 0.0 <= lo <= total["win_rate"] <= hi <= 1.0
    bad = server.post(
        "/evaluations",
        json={
            "policy_a": {"kind": "checkpoint", "run_id": trained["id"], "team": "red"},
            "policy_b": {"kind": "scripted"},
            "scenario": {"n_red": 3, "n_blue": 3},
        },
    )
    assert bad.status_code == 422 and "scenario" in detail_text(bad)
    unknown = server.post(
        "/evaluations",
        json={"policy_a": {"kind": "checkpoint", "run_id": "nosuchrun"}, "policy_b": {}},
    )
    assert unknown.status_code == 422


def test_crossplay_table_over_http_and_cli(server, trained, tmp_path, capsys):
    first_checkpoint(server, trained["id"])
    request = {
        "policies": [
            {
                "name": "learned",
                "group": "learned",
                "policy": {"kind": "checkpoint", "run_id": trained["id"], "team": "blue"},
            },
            {
                "name": "random",
                "group": "scripted",
                "policy": {"kind": "scripted", "name": "random"},
            },
            {
                "name": "greedy",
                "group": "scripted",
                "policy": {"kind": "scripted", "name": "greedy"},
            },
        ],
        "episodes": 8,
        "seeds": [0, 1],
    }
    r = server.post("/crossplay", json=request)
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/crossplay/{job['id']}"
    assert job["result"] == {"pairs_done": 0, "pairs_total": 3}
    deadline = time.monotonic() + 180
    while job["state"] == "running" and time.monotonic() < deadline:
        time.sleep(0.5)
        job = server.get(f"/crossplay/{job['id']}").json()
    assert job["state"] == "succeeded", job
    result = job["result"]
    assert result["pairs_done"] == 3
    payoff = result["table"]["payoff"]
    for i in range(3):
        for j in range(3):
            assert payoff[i][j] == pytest.approx(-payoff[j][i])
    cell = result["table"]["results"][0][1]
    assert cell["episodes"] == 8 * 2 * 2  # per seed and side
    assert sorted(x["name"] for x in result["ratings"]) == ["greedy", "learned", "random"]
    assert sum(result["equilibrium"]["rows"].values()) == pytest.approx(1.0)
    (pop,) = result["populations"]
    assert (pop["rows_group"], pop["cols_group"]) == ("learned", "scripted")
    assert server.get("/crossplay").json()["count"] >= 1
    listed = server.get("/crossplay", params={"summary": "true"}).json()["data"]
    assert listed[0]["result"] == {"pairs_done": 3, "pairs_total": 3}
    # The same request through the CLI prints the table and the ratings.
    path = tmp_path / "crossplay.json"
    path.write_text(json.dumps(request))
    assert swarm(["crossplay", str(path), "--server", server.url, "--token", TOKEN]) == 0
    out = capsys.readouterr().out
    assert "ratings" in out and "meta-game equilibrium" in out and "learned" in out
    # Bad requests name the field.
    twice = {**request, "policies": request["policies"][:2] + [request["policies"][1]]}
    r = server.post("/crossplay", json=twice)
    assert r.status_code == 422 and "unique" in detail_text(r)
    uneven = {
        "policies": request["policies"][1:],
        "scenario": {"n_red": 2, "n_blue": 3},
    }
    r = server.post("/crossplay", json=uneven)
    assert r.status_code == 422 and "equal teams" in detail_text(r)
    assert server.get("/crossplay/nosuch").status_code == 404


def test_cli_client(server, ended, capsys):
    common = ["--server", server.url, "--token", TOKEN]
    assert swarm(["runs", *common]) == 0
    out = capsys.readouterr().out
    assert ended["id"] in out and "stopped" in out
    assert swarm(["status", ended["id"], *common]) == 0
    assert "episode" in capsys.readouterr().out
    assert (
        swarm(
            [
                "submit",
                "--preset",
                "masac-vs-maddpg",
                "--episodes",
                "10",
                "--workers",
                "40",
                *common,
            ]
        )
        == 2
    )
    assert "workers" in capsys.readouterr().err
    assert swarm(["scale", ended["id"], "2", *common]) == 2  # it has ended: 409
    assert "only a running run" in capsys.readouterr().err
    assert swarm(["stop", "nosuchrun", *common]) == 2
    assert "not found" in capsys.readouterr().err
    assert swarm(["runs", "--server", "http://127.0.0.1:9"]) == 1


def test_restart_loses_nothing(server, trained, tmp_path):
    # A second run is left training across the restart: it is suspended with a checkpoint
    # and resumed when the control plane comes back.
    cfg = tmp_path / "run.json"
    cfg.write_text(json.dumps(small_run(name="across", episodes=150)))
    assert swarm(["submit", str(cfg), "--server", server.url, "--token", TOKEN]) == 0
    across = server.get("/runs", params={"limit": 1}).json()["data"][0]
    assert across["name"] == "across"
    server.wait_for(across["id"], lambda x: x["progress"]["episodes"] >= 10)
    before_runs = {r["id"]: r["state"] for r in server.get("/runs").json()["data"]}
    before_hist = server.get(f"/runs/{trained['id']}/metrics").json()
    server.restart()
    after_runs = {r["id"]: r["state"] for r in server.get("/runs").json()["data"]}
    assert after_runs == before_runs
    assert server.get(f"/runs/{trained['id']}/metrics").json() == before_hist
    done = server.wait_for(across["id"], lambda x: x["state"] == "succeeded", timeout=300)
    assert done["progress"]["episodes"] == 150
    eps = server.get(f"/runs/{across['id']}/metrics", params={"name": "env_steps"}).json()
    assert eps["episodes"]["episode"] == list(range(1, 151))  # no gap, no double
    logs = log_texts(server, across["id"])
    assert any("resumed from the checkpoint" in t for t in logs), logs
    assert swarm(["watch", across["id"], "--server", server.url]) == 0


def test_a_failed_run_shows_its_traceback_over_http_and_events(server):
    # The run folder becomes a file while the run trains: its files cannot be written.
    run = server.submit(small_run(name="breaks", episodes=100_000, checkpoint_every=40))
    server.wait_for(run["id"], lambda r: r["progress"]["episodes"] >= 5)
    out_dir = server.data_dir / run["id"]
    for _ in range(20):  # the run may make its folder again between the two calls
        shutil.rmtree(out_dir, ignore_errors=True)
        with contextlib.suppress(IsADirectoryError):
            out_dir.write_text("not a folder")
            break
    assert out_dir.is_file()
    failed = server.wait_for(run["id"], lambda r: r["state"] != "running", timeout=300)
    assert failed["state"] == "failed", failed
    assert failed["reason"] and failed["reason"].split(":")[0].endswith("Error"), failed
    detail = failed["detail"]
    assert detail.startswith("Traceback (most recent call last)") and str(out_dir) in detail
    events = sse_events(f"{server.url}/runs/{run['id']}/events")
    ends = [d for _, kind, d in events if kind == "state" and d["state"] == "failed"]
    assert len(ends) == 1 and ends[0]["detail"] == detail and ends[0]["reason"] == failed["reason"]
    listed = {r["id"]: r for r in server.get("/runs").json()["data"]}
    assert listed[run["id"]]["detail"] == detail
    # The control plane's log: one JSON object per line, this run's failure with its id.
    lines = [json.loads(x) for x in server.log.read_text().splitlines() if x.startswith("{")]
    logged = [x for x in lines if x.get("run_id") == run["id"] and x["level"] == "error"]
    assert logged and "Traceback" in logged[0]["message"], lines[-5:]
    assert any(x.get("run_id") == run["id"] and "admitted" in x["message"] for x in lines)


def test_presets_and_an_on_policy_run_through_the_api(server):
    presets = server.get("/presets").json()
    assert {"mappo-vs-greedy", "mappo-selfplay", "mappo-vs-tactical", "paper-maddpg"} <= set(
        presets
    )
    assert presets["mappo-vs-greedy"]["red"]["kind"] == "mappo"
    assert presets["mappo-vs-greedy"]["blue"]["name"] == "greedy"
    unknown = server.post("/runs", json={"preset": "mappo-vs-nobody"})
    assert unknown.status_code == 422
    assert "preset must be one of" in detail_text(unknown) and "mappo-vs-greedy" in detail_text(
        unknown
    )
    both = server.post("/runs", json={"preset": "mappo-vs-greedy", "config": small_run()})
    assert both.status_code == 422 and "exactly one of config" in detail_text(both)
    bad = small_run(red={"kind": "mappo", "config": {"segment_steps": 0}})
    refused = server.post("/runs", json={"config": bad})
    assert refused.status_code == 422 and "segment_steps" in detail_text(refused)

    # A MAPPO team against a MADDPG team, through the control plane to its end.
    mappo = {"kind": "mappo", "config": {"hidden": [16, 16], "segment_steps": 10, "epochs": 2}}
    run = server.submit(small_run(name="on-policy", red=mappo, episodes=120))
    done = server.wait_for(run["id"], lambda r: r["state"] in ("succeeded", "failed"), 300)
    assert done["state"] == "succeeded", done
    assert done["progress"]["updates"]["red"] > 0 and done["progress"]["updates"]["blue"] > 0
    rows = server.get(f"/runs/{run['id']}/metrics", params={"name": "red_critic_loss"}).json()
    values = [v for v in rows["episodes"]["red_critic_loss"] if v is not None and v == v]
    assert values and all(v >= 0 for v in values)  # the value loss of the PPO updates
    ev = server.post(
        "/evaluations",
        json={
            "policy_a": {"kind": "checkpoint", "run_id": run["id"], "team": "red"},
            "policy_b": {"kind": "scripted", "name": "greedy"},
            "episodes": 10,
        },
    )
    assert ev.status_code == 202, ev.text
    deadline = time.monotonic() + 180
    while (got := server.get(f"/evaluations/{ev.json()['id']}").json())["state"] == "running":
        assert time.monotonic() < deadline
        time.sleep(0.5)
    assert got["state"] == "succeeded", got
    assert got["result"]["total"]["episodes"] == 20

    # A preset by name: the stored run is the preset's config; stopped at once.
    named = server.post("/runs", json={"preset": "mappo-vs-greedy", "submission_id": "preset-1"})
    assert named.status_code == 201, named.text
    assert named.json()["config"]["red"]["kind"] == "mappo"
    assert named.json()["config"]["name"] == "mappo-vs-greedy"
    stopped = server.post(f"/runs/{named.json()['id']}/stop")
    assert stopped.status_code == 202
    server.wait_for(named.json()["id"], lambda r: r["state"] in ("stopped", "succeeded"), 300)


LEAGUE = {
    "kind": "league",
    "anchors": ["random", "greedy"],
    "snapshot_every": 40,
    "max_members": 4,
    "latest_share": 0.2,
    "anchor_share": 0.4,
}
SMALL_MAPPO = {"kind": "mappo", "config": {"hidden": [16, 16], "segment_steps": 10, "epochs": 1}}


def test_a_league_run_shows_its_pool_over_http_sse_prometheus_and_the_cli(server, capsys):
    # Bad input first: nothing is stored.
    bad = server.post(
        "/runs", json={"config": small_run(red=SMALL_MAPPO, blue={**LEAGUE, "anchors": ["boss"]})}
    )
    assert bad.status_code == 422 and "anchors" in detail_text(bad)
    shares = {**LEAGUE, "latest_share": 0.7, "anchor_share": 0.6}
    bad = server.post("/runs", json={"config": small_run(red=SMALL_MAPPO, blue=shares)})
    assert bad.status_code == 422 and "latest_share + anchor_share" in detail_text(bad)
    outside = {**LEAGUE, "frozen": [{"checkpoint": "/etc/passwd"}]}
    bad = server.post("/runs", json={"config": small_run(red=SMALL_MAPPO, blue=outside)})
    assert bad.status_code == 422
    assert bad.json()["detail"][0]["loc"] == ["body", "config", "blue", "frozen", 0, "checkpoint"]

    # Long enough to be still training while it is looked at; stopped at the end.
    run = server.submit(small_run(name="league", red=SMALL_MAPPO, blue=LEAGUE, episodes=100_000))
    assert run["links"]["league"] == f"/runs/{run['id']}/league"
    rid = run["id"]

    def pooled() -> dict | None:
        body = server.get(f"/runs/{rid}/league").json()
        left = any(e["event"] == "leave" for e in body["events"])
        return body if left and any(m["kind"] == "snapshot" for m in body["members"]) else None

    deadline = time.monotonic() + 240
    while (pool := pooled()) is None:
        assert time.monotonic() < deadline, "no snapshot joined and left"
        time.sleep(0.5)
    assert sum(m["weight"] for m in pool["members"]) == pytest.approx(1.0)
    assert {"latest", "anchor:random", "anchor:greedy"} <= {m["id"] for m in pool["members"]}
    text = server.get("/metrics").text  # the run is still training: its members are series
    families = {f.name: f for f in text_string_to_metric_families(text)}
    members = {
        s.labels["member"]
        for s in families["swarm_league_member_weight"].samples
        if s.labels["run"] == rid
    }
    assert "anchor:greedy" in members
    assert server.post(f"/runs/{rid}/stop").status_code == 202
    done = server.wait_for(rid, lambda r: r["state"] in ("stopped", "failed"), 300)
    assert done["state"] == "stopped", done

    pool = server.get(f"/runs/{rid}/league").json()
    games = sum(m["games"] for m in pool["members"]) + sum(
        d["wins"] + d["draws"] + d["losses"] for d in pool["departed"]
    )
    assert games == pool["episode"] == done["progress"]["episodes"]
    assert all(m["wins"] + m["draws"] + m["losses"] == m["games"] for m in pool["members"])
    joins = [e for e in pool["events"] if e["event"] == "join"]
    assert len(joins) >= 3 and any(e["event"] == "leave" for e in pool["events"])
    # The same joins and leaves came over the event stream, as `league` events.
    streamed = [
        d for _, kind, d in sse_events(f"{server.url}/runs/{rid}/events") if kind == "league"
    ]
    assert [(e["event"], e["member"]) for e in streamed] == [
        (e["event"], e["member"]) for e in pool["events"]
    ]
    assert swarm(["league", rid, "--server", server.url]) == 0
    out = capsys.readouterr().out
    assert "anchor:greedy" in out and joins[0]["member"] in out
    # A run without a league has no pool.
    other = server.get(f"/runs/{server.submit(small_run(episodes=8))['id']}/league")
    assert other.status_code == 404 and "not a league" in other.text
