"""The control plane's parts without a server: settings, the store (SQLite and PostgreSQL),
its migrations, the run view."""

from __future__ import annotations

import json
import shutil
import sqlite3
from collections import deque

import pytest
import sqlalchemy
from pydantic import ValidationError

from services.cli import main as swarm
from services.control.database import MIGRATIONS, DatabaseError, connect, migrate
from services.control.run_views import RunView, mean_rewards
from services.control.settings import ServiceSettings, is_loopback
from services.control.store import JobRecord, RunRecord, Store


def test_binding_beyond_loopback_needs_a_token(capsys):
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.1.2.3")
    with pytest.raises(ValueError, match="set a token"):
        ServiceSettings(host="0.0.0.0").check_exposure()
    ServiceSettings(host="0.0.0.0", token="long-enough-token").check_exposure()
    assert swarm(["serve", "--host", "0.0.0.0", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "--host" in err and "set a token" in err


def test_settings_refuse_bad_values_by_name(monkeypatch, capsys):
    assert ServiceSettings(database_url="postgresql://u:p@db/swarm").database_url
    for url, says in [
        ("mysql://u@db/swarm", "scheme 'mysql' is not supported"),
        ("sqlite://", "sqlite:///PATH"),
        ("sqlite:///:memory:", "sqlite:///PATH"),
        ("postgresql://u@db", "must name a database"),
        ("postgresql+asyncpg://u@db/x", "driver 'asyncpg'"),
        ("not a url", "sqlite:///PATH or postgresql://"),
    ]:
        with pytest.raises(ValidationError, match=says):
            ServiceSettings(database_url=url)
    with pytest.raises(ValidationError, match="at least 8"):
        ServiceSettings(token="short")
    monkeypatch.setenv("SWARM_PORT", "70000")
    with pytest.raises(ValidationError, match="port"):
        ServiceSettings()
    monkeypatch.delenv("SWARM_PORT")
    monkeypatch.setenv("SWARM_MAX_ACTIVE_RUNS", "2")
    assert ServiceSettings().max_active_runs == 2
    assert swarm(["serve", "--database-url", "mysql://x"]) == 2
    assert "--database-url" in capsys.readouterr().err


def test_store_keeps_runs_items_and_evaluations(database_url, tmp_path):
    store = Store(database_url)
    assert store.mode == ("wal" if database_url.startswith("sqlite") else "postgresql")
    store.insert_run(
        RunRecord(
            id="abc",
            submission_id="k1",
            name="n",
            state="pending",
            config={"episodes": 3},
            out_dir=str(tmp_path / "abc"),
            created_at=1.0,
        )
    )
    items = [(1, "state", None, '{"state": "pending"}')]
    items += [(i + 2, "episode", i + 1, json.dumps({"episode": i + 1})) for i in range(3)]
    store.append_items("abc", items, state="running", progress={"episodes": 3})
    with pytest.raises(sqlalchemy.exc.IntegrityError):  # item numbers are unique per run
        store.append_items("abc", [(2, "log", None, "{}")], state="failed")
    row = store.run("abc")
    assert row.state == "running" and row.progress == {"episodes": 3}  # rolled back
    assert row.generation == 0 and row.host_cursor == 0 and row.detail is None  # the defaults
    assert store.run_by_submission("k1").id == "abc" and store.run_by_submission("k2") is None
    assert [s for s, *_ in store.items("abc", after=2)] == [3, 4]
    assert store.drop_episodes_after("abc", 1) == 2
    assert [e for _, kind, e, _ in store.items("abc") if kind == "episode"] == [1]
    with pytest.raises(KeyError, match="not runs columns"):
        store.update_run("abc", colour="red")
    for i, state in enumerate(["running", "succeeded", "failed"]):
        store.insert_job(
            "evaluations",
            JobRecord(id=f"e{i}", state=state, request={"battles": i}, created_at=10.0 + i),
        )
    store.update_job("evaluations", "e0", state="succeeded", result={"wins": [1, 2]})
    page, total = store.jobs("evaluations", limit=2, offset=0)
    assert [j.id for j in page] == ["e2", "e1"] and total == 3  # newest first
    assert store.jobs("evaluations", states=["succeeded"])[1] == 2
    assert store.job("evaluations", "e0").result == {"wins": [1, 2]}
    assert store.job("crossplays", "e0") is None
    store.close()
    again = Store(database_url)  # a restart reads the same database
    assert again.runs(states=["running"])[1] == 1 and again.last_seq("abc") == 2
    assert again.runs(limit=0) == ([], 1)
    again.close()


def test_the_poller_and_the_readers_share_the_database_across_threads(database_url):
    """Writers in several threads, readers beside them: every item lands once, in order."""
    import threading

    store = Store(database_url)
    for r in range(4):
        store.insert_run(
            RunRecord(
                id=f"r{r}", name="n", state="running", config={}, out_dir="/x", created_at=float(r)
            )
        )

    def write(run: str) -> None:
        for chunk in range(20):
            batch = [(chunk * 10 + i + 1, "episode", chunk * 10 + i + 1, "{}") for i in range(10)]
            store.append_items(run, batch, host_cursor=(chunk + 1) * 10)

    seen: list[list[int]] = [[], []]

    def read(counts: list[int]) -> None:
        for _ in range(50):
            counts.append(len(store.items("r0")))

    threads = [threading.Thread(target=write, args=(f"r{r}",)) for r in range(4)]
    threads += [threading.Thread(target=read, args=(counts,)) for counts in seen]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    for r in range(4):
        assert [s for s, *_ in store.items(f"r{r}")] == list(range(1, 201))
        assert store.run(f"r{r}").host_cursor == 200
    for counts in seen:  # each reader saw whole chunks, never fewer items than before
        assert counts == sorted(counts) and all(n % 10 == 0 for n in counts)
    store.close()


# The runs table and its neighbours as the control plane made them before migrations (the
# release of 2026-12-21): no alembic_version, ``runs.detail`` added by hand, a row in each.
TODAYS_SCHEMA = """
CREATE TABLE runs (
    id TEXT PRIMARY KEY, submission_id TEXT UNIQUE, name TEXT NOT NULL, state TEXT NOT NULL,
    reason TEXT, detail TEXT, config TEXT NOT NULL, out_dir TEXT NOT NULL,
    progress TEXT NOT NULL DEFAULT '{}', created_at REAL NOT NULL, started_at REAL,
    ended_at REAL, host_cursor INTEGER NOT NULL DEFAULT 0, generation INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX runs_by_state ON runs (state, created_at);
CREATE TABLE items (
    run_id TEXT NOT NULL REFERENCES runs (id), seq INTEGER NOT NULL, kind TEXT NOT NULL,
    episode INTEGER, data TEXT NOT NULL, PRIMARY KEY (run_id, seq)
);
CREATE TABLE evaluations (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, reason TEXT, request TEXT NOT NULL,
    result TEXT, created_at REAL NOT NULL, ended_at REAL
);
CREATE TABLE crossplays (
    id TEXT PRIMARY KEY, state TEXT NOT NULL, reason TEXT, request TEXT NOT NULL,
    result TEXT, created_at REAL NOT NULL, ended_at REAL
);
INSERT INTO runs (id, name, state, reason, detail, config, out_dir, progress, created_at,
                  host_cursor, generation)
VALUES ('r1', 'n', 'succeeded', NULL, NULL, '{"episodes": 3}', '/tmp/r1', '{"episodes": 3}',
        1.0, 4, 2);
INSERT INTO items VALUES ('r1', 1, 'state', NULL, '{"state": "running"}');
INSERT INTO items VALUES ('r1', 2, 'episode', 1, '{"episode": 1}');
INSERT INTO evaluations VALUES ('e1', 'succeeded', NULL, '{"battles": 4}', '{"wins": 3}', 2.0, 3.0);
INSERT INTO crossplays VALUES ('c1', 'failed', 'boom', '{"policies": []}', NULL, 2.0, 3.0);
"""


def test_a_database_made_by_todays_schema_is_migrated_in_place(tmp_path, caplog):
    path = tmp_path / "swarm.db"
    old = sqlite3.connect(path)
    old.executescript(TODAYS_SCHEMA)
    old.close()
    with caplog.at_level("INFO", logger="services.control.store"):
        store = Store(f"sqlite:///{path}")
    assert "schema revision None -> " in caplog.text
    row = store.run("r1")
    assert (row.state, row.config, row.progress, row.host_cursor, row.generation) == (
        "succeeded",
        {"episodes": 3},
        {"episodes": 3},
        4,
        2,
    )
    assert store.items("r1") == [
        (1, "state", None, '{"state": "running"}'),
        (2, "episode", 1, '{"episode": 1}'),
    ]
    assert store.job("evaluations", "e1").result == {"wins": 3}
    assert store.job("crossplays", "c1").reason == "boom"
    store.close()
    revision = sqlite3.connect(path).execute("SELECT version_num FROM alembic_version").fetchall()
    assert revision == [(migrate(connect(f"sqlite:///{path}"))[1],)]  # at the head; again: no-op


def test_an_older_database_gains_the_new_columns_and_keeps_its_runs(tmp_path, caplog):
    # The runs table as it was before the ``detail`` column (a failed run's traceback).
    path = tmp_path / "swarm.db"
    old = sqlite3.connect(path)
    old.executescript(
        """
        CREATE TABLE runs (
            id TEXT PRIMARY KEY, submission_id TEXT UNIQUE, name TEXT NOT NULL,
            state TEXT NOT NULL, reason TEXT, config TEXT NOT NULL, out_dir TEXT NOT NULL,
            progress TEXT NOT NULL DEFAULT '{}', created_at REAL NOT NULL, started_at REAL,
            ended_at REAL, host_cursor INTEGER NOT NULL DEFAULT 0,
            generation INTEGER NOT NULL DEFAULT 0
        );
        INSERT INTO runs (id, name, state, reason, config, out_dir, created_at)
        VALUES ('old1', 'n', 'failed', 'ValueError: x', '{"episodes": 3}', '/tmp/old1', 1.0);
        """
    )
    old.close()
    with caplog.at_level("INFO", logger="services.control.store"):
        store = Store(f"sqlite:///{path}")
    assert "added column runs.detail" in caplog.text
    assert "schema revision None -> " in caplog.text
    row = store.run("old1")
    assert row.state == "failed" and row.reason == "ValueError: x" and row.detail is None
    store.update_run("old1", detail="Traceback (most recent call last): ...")
    store.close()
    again = Store(f"sqlite:///{path}")  # opening it again changes nothing
    assert again.run("old1").detail.startswith("Traceback")
    assert again.runs()[1] == 1


def test_a_database_newer_than_the_code_is_refused_and_left_alone(database_url, capsys):
    store = Store(database_url)
    store.insert_run(
        RunRecord(id="keep", name="n", state="succeeded", config={}, out_dir="/x", created_at=1.0)
    )
    with store.engine.begin() as conn:
        conn.execute(sqlalchemy.text("UPDATE alembic_version SET version_num = '9999'"))
    store.close()
    with pytest.raises(DatabaseError, match="revision '9999', newer than this code"):
        Store(database_url)
    assert swarm(["serve", "--port", "0", "--database-url", database_url]) == 1
    assert "newer than this code" in capsys.readouterr().err
    with connect(database_url).connect() as conn:  # nothing was changed or lost
        assert conn.execute(sqlalchemy.text("SELECT version_num FROM alembic_version")).all() == [
            ("9999",)
        ]
        assert conn.execute(sqlalchemy.text("SELECT id FROM runs")).all() == [("keep",)]


def test_a_migration_that_fails_half_way_leaves_the_database_as_it_was(database_url, tmp_path):
    store = Store(database_url)
    store.insert_run(
        RunRecord(id="keep", name="n", state="running", config={}, out_dir="/x", created_at=1.0)
    )
    store.close()
    scripts = tmp_path / "migrations"
    shutil.copytree(MIGRATIONS, scripts)
    head = migrate(connect(database_url))[1]
    (scripts / "versions" / "9000_breaks.py").write_text(
        "import sqlalchemy as sa\n"
        "from alembic import op\n"
        f"revision, down_revision = '9000', {head!r}\n"
        "def upgrade():\n"
        "    op.add_column('runs', sa.Column('colour', sa.Text))\n"
        "    op.create_table('teams', sa.Column('id', sa.Text, primary_key=True))\n"
        "    op.execute(\"UPDATE runs SET state = 'broken'\")\n"
        "    raise RuntimeError('half-way')\n"
    )
    with pytest.raises(RuntimeError, match="half-way"):
        migrate(connect(database_url), scripts)
    engine = connect(database_url)
    inspector = sqlalchemy.inspect(engine)
    assert "teams" not in inspector.get_table_names()
    assert "colour" not in {c["name"] for c in inspector.get_columns("runs")}
    with engine.connect() as conn:
        assert conn.execute(sqlalchemy.text("SELECT version_num FROM alembic_version")).all() == [
            (head,)
        ]
        assert conn.execute(sqlalchemy.text("SELECT id, state FROM runs")).all() == [
            ("keep", "running")
        ]


def test_an_unreachable_database_is_a_clear_exit(capsys):
    from tests.serving import free_port

    url = f"postgresql://swarm:secret-pw@127.0.0.1:{free_port()}/swarm"
    with pytest.raises(DatabaseError, match="cannot use the database") as caught:
        Store(url)
    assert "secret-pw" not in str(caught.value)  # the password is never printed
    assert swarm(["serve", "--port", "0", "--database-url", url]) == 1
    err = capsys.readouterr().err
    assert "cannot use the database postgresql+psycopg://swarm:***@127.0.0.1" in err


def test_run_view_columns_and_window_mean_rewards():
    view = RunView(window=2)
    recent = {t: deque(maxlen=2) for t in ("red", "blue")}
    for i, (r, b) in enumerate([(1.0, -1.0), (3.0, 1.0), (5.0, float("nan"))], start=1):
        rec = {"episode": i, "red_return": r, "blue_return": b}
        rec |= mean_rewards(rec, recent)
        view.add(i, "episode", json.dumps(rec).replace("NaN", "null"))
    assert view.episodes["episode"] == [1, 2, 3]
    assert view.episodes["red_mean_reward"] == [1.0, 2.0, 4.0]  # window of 2
    assert view.episodes["blue_mean_reward"] == [-1.0, 0.0, 0.0]  # NaN returns skipped
    view.add(4, "state", '{"state": "stopped", "reason": null}')
    assert view.state == "stopped" and view.logs[-1]["kind"] == "state"
    assert [s for s, *_ in view.after(2)] == [3, 4]


def test_the_segment_queue_hands_over_everything_and_holds_workers_back():
    from services.runtime.segment_queue import SegmentQueue, SegmentRef

    q = SegmentQueue(["red"])
    assert not q.full(workers=2)
    q.put("red", SegmentRef(worker=0, version=3, refs=["a"]))
    assert not q.full(workers=2) and q.full(workers=1)  # one queued segment per worker
    q.put("red", SegmentRef(worker=1, version=4, refs=["b"]))
    assert q.full(workers=2) and q.pending("red") == 2
    taken = q.take("red")
    assert [s.version for s in taken] == [3, 4] and q.pending("red") == 0
    q.record("red", consumed=1, stale=1, lost=0)
    assert q.counts["red"] == {"made": 2, "consumed": 1, "stale": 1, "lost": 0}
    assert not q.full(workers=0)  # no active worker: a single queued segment would park one
    q.put("red", SegmentRef(worker=0, version=5, refs=["c"]))
    assert q.full(workers=0)


def test_health_reports_the_poller_now_not_its_first_error_ever(tmp_path, monkeypatch, caplog):
    """A failed poll round makes /healthz "degraded" (logged once); the next good round
    clears it."""
    from services.control.manager import RunManager

    settings = ServiceSettings(data_dir=tmp_path / "runs")
    manager = RunManager(settings, Store(f"sqlite:///{tmp_path / 'swarm.db'}"))
    calls = {"n": 0}

    def admit() -> None:
        calls["n"] += 1
        if calls["n"] <= 2:
            raise OSError("disk I/O error")

    monkeypatch.setattr(manager, "_admit", admit)
    with caplog.at_level("INFO", logger="services.control.poller"):
        manager.poller.round()
        manager.poller.round()
        assert manager.poll_errors == {"loop": "OSError: disk I/O error"}
        failed = [r for r in caplog.records if r.levelname == "ERROR"]
        assert len(failed) == 1 and "disk I/O error" in failed[0].getMessage()
        manager.poller.round()
    assert manager.poll_errors == {}
    assert any("succeed again" in r.getMessage() for r in caplog.records)


def test_zero_active_runs_pauses_admission(tmp_path):
    """``max_active_runs=0`` drains the service: the poller admits nothing (and asks Ray
    for nothing), every submitted run waits as pending; below 0 is refused by name."""
    from services.control.manager import RunManager
    from tests.helpers import small_run

    with pytest.raises(ValidationError, match="max_active_runs"):
        ServiceSettings(max_active_runs=-1)
    store = Store(f"sqlite:///{tmp_path / 'swarm.db'}")
    manager = RunManager(ServiceSettings(data_dir=tmp_path / "runs", max_active_runs=0), store)
    for n in range(2):
        store.insert_run(
            RunRecord(
                id=f"r{n}",
                name="n",
                state="pending",
                config=small_run().model_dump(mode="json"),
                out_dir=str(tmp_path / f"r{n}"),
                created_at=float(n),
            )
        )
    for _ in range(3):
        manager.poller.round()
    assert manager.poll_errors == {} and len(manager.hosts) == 0
    assert [store.run(f"r{n}").state for n in range(2)] == ["pending", "pending"]


def test_readers_never_wait_for_a_database_write(tmp_path, monkeypatch):
    """While the poller is inside a slow SQLite write of a run's items, the metrics reply
    and the event stream of that run are served from memory: they return before the write
    ends (issue 20: no handler takes a lock held across a database write)."""
    import threading

    from services.control.manager import RunManager

    store = Store(f"sqlite:///{tmp_path / 'swarm.db'}")
    manager = RunManager(ServiceSettings(data_dir=tmp_path / "runs"), store)
    store.insert_run(
        RunRecord(
            id="r1",
            name="n",
            state="running",
            config={"metrics_window": 10},
            out_dir=str(tmp_path / "r1"),
            created_at=1.0,
        )
    )
    manager.views.add("r1", "log", {"text": "first"})
    assert [kind for _, kind, _ in manager.views.events_after("r1", 0)[0]] == ["log"]

    writing, readers_done = threading.Event(), threading.Event()
    append = store.append_items

    def slow_append(*args, **kw):  # a write that lasts until the readers have their replies
        writing.set()
        finished_first = readers_done.wait(timeout=30)
        append(*args, **kw)
        return finished_first

    monkeypatch.setattr(store, "append_items", slow_append)
    writer = threading.Thread(target=manager.views.add, args=("r1", "log", {"text": "second"}))
    writer.start()
    assert writing.wait(timeout=30)
    body = json.loads(manager.views.metrics("r1", None, None, None))
    now = manager.views.metrics_now("r1", None, None, None)  # no wait: the view is in memory
    assert now is not None and json.loads(now) == body
    assert manager.views.metrics_now("other", None, None, None) is None  # not loaded: a thread
    items, ended = manager.views.events_after("r1", 0)
    latest = manager.views.latest("r1")
    readers_done.set()  # only now may the write finish
    writer.join(timeout=30)
    assert [x["text"] for x in body["logs"]] == ["first"] and len(items) == 1 and not ended
    assert latest == {"episode": None, "throughput": None}
    assert json.loads(manager.views.metrics_now("r1", None, None, None))["last_event_id"] == 2
    assert [json.loads(d)["text"] for _, _, d in manager.views.events_after("r1", 0)[0]] == [
        "first",
        "second",
    ]


def test_a_job_ends_with_its_result_or_the_logged_cause_of_its_failure(tmp_path, caplog):
    import threading

    from services.control.jobs import Jobs
    from services.control.run_files import RunFiles

    store = Store(f"sqlite:///{tmp_path / 'swarm.db'}")
    jobs = Jobs(ServiceSettings(data_dir=tmp_path), store, RunFiles(store), threading.Event())
    for job_id in ("ok", "bad"):
        store.insert_job(
            "evaluations", JobRecord(id=job_id, state="running", request={}, created_at=1.0)
        )

    class TaskError(Exception):  # the shape of a Ray task error: the task's own under .cause
        cause = ValueError("checkpoint ckpt-00000040.pt is not a checkpoint")

    jobs._end("evaluations", "ok", result={"total": {"episodes": 20}})
    with caplog.at_level("WARNING", logger="services.control.jobs"):
        jobs._end("evaluations", "bad", error=TaskError("wrapped"))
    ok, bad = store.job("evaluations", "ok"), store.job("evaluations", "bad")
    assert ok.state == "succeeded" and ok.result == {"total": {"episodes": 20}}
    assert ok.ended_at is not None and bad.ended_at is not None
    assert bad.state == "failed" and bad.reason.startswith("ValueError: checkpoint")
    assert "evaluations bad failed: ValueError" in caplog.text


def test_throughput_rows_are_rates_since_the_last_and_the_csv_has_one_header(tmp_path):
    import csv
    import math

    from services.runtime.throughput import THROUGHPUT_COLUMNS, Throughput, lag_stats

    assert all(math.isnan(v) for v in lag_stats([]).values())
    assert lag_stats(deque([0, 1, 1, 2, 9])) == pytest.approx({"p50": 1.0, "p95": 7.6, "max": 9.0})
    meter = Throughput(tmp_path, {"red": 0})
    t0 = meter.t0
    assert not meter.due(t0 + 1.0) and meter.due(t0 + meter.report_every_s)
    lag = lag_stats([1])
    spi = {"red": {"inserted": 1000.0, "held": 2.5}}
    first = meter.add(
        t0 + 2.0, episodes=5, env_steps=400, workers=2, updates={"red": 10}, lag=lag, spi=spi
    )
    second = meter.add(
        t0 + 4.0,
        episodes=9,
        env_steps=1000,
        workers=3,
        updates={"red": 14},
        lag=lag,
        spi={"red": {"inserted": 1600.0, "held": 2.4}},
    )
    assert first["env_steps_per_s"] == pytest.approx(200.0)
    assert second["env_steps_per_s"] == pytest.approx(300.0)  # (1000 - 400) / 2 s
    assert second["transitions_per_s"] == pytest.approx(300.0)
    assert second["red_updates_per_s"] == pytest.approx(2.0)
    assert second["red_samples_per_insert"] == 2.4
    assert math.isnan(second["blue_samples_per_insert"]) and meter.rows == [first, second]
    # On-policy runs have no replay: no transition rate rather than a zero.
    assert math.isnan(
        meter.add(
            t0 + 6.0, episodes=9, env_steps=1000, workers=3, updates={"red": 14}, lag=lag, spi={}
        )["transitions_per_s"]
    )
    for row in meter.rows:
        meter.write(row)
    with (tmp_path / "throughput.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and list(rows[0]) == list(THROUGHPUT_COLUMNS)
    assert float(rows[1]["env_steps"]) == 1000


def test_worker_ids_and_episode_counts_continue_across_a_checkpoint():
    import threading

    from agents.run_config import preset
    from services.runtime.fleet import WorkerFleet, WorkerSlot
    from services.runtime.shards import ReplayShards

    run = preset("mappo-vs-greedy")
    lock = threading.Lock()
    fleet = WorkerFleet(run, ReplayShards(run, {}), lock)
    fleet.slots = {0: WorkerSlot(0, None, "n", 1), 1: WorkerSlot(1, None, "n", 2, retiring=True)}
    fleet.next_id = 2
    fleet.count(0, 7)
    fleet.count(1, 3)
    assert [s.worker_id for s in fleet.active()] == [0] and fleet.pids() == {0: 1}
    again = WorkerFleet(run, ReplayShards(run, {}), lock)
    again.restore(json.loads(json.dumps(fleet.state())))  # as the checkpoint stores it
    assert again.next_id == 2 and again.episodes_by_worker == {0: 7, 1: 3}
    assert ReplayShards(run, {}).of(5) is None  # an on-policy run has no replay
