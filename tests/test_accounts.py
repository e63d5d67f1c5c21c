"""Accounts and roles: hashed tokens, revocation, timing-safe checks, and every route family
of a real ``swarm serve`` with accounts, as a viewer, two members and an admin."""

from __future__ import annotations

import time

import httpx
import pytest

from services.cli import main as swarm
from services.control import accounts
from services.control.accounts import (
    AuthError,
    Principal,
    allowed,
    authenticate,
    create_user,
    rotate_token,
)
from services.control.settings import ServiceSettings
from services.control.store import Store
from tests.serving import Server, small_run


def test_tokens_are_hashed_checked_revoked_and_rotated(database_url):
    store = Store(database_url)
    user, token = create_user(store, "ana", "member")
    assert authenticate(store, token) == Principal("ana", "member")
    secret = token.split("_", 2)[2]  # swarm_<id>_<secret>; the secret may hold "_"
    stored = store.user(user.id)
    assert secret not in repr(stored) and stored.token_hash == accounts.digest(secret)
    for bad in (token[:-1] + ("A" if token[-1] != "A" else "B"), "swarm_nosuch_x", "s3cret", ""):
        with pytest.raises(AuthError, match="not valid"):
            authenticate(store, bad)
    store.update_user(user.id, revoked_at=time.time())
    with pytest.raises(AuthError, match="revoked"):
        authenticate(store, token)
    fresh = rotate_token(store, store.user(user.id))
    assert authenticate(store, fresh).name == "ana"  # a new token restores the account
    with pytest.raises(AuthError, match="not valid"):
        authenticate(store, token)  # the old one stays dead
    store.update_user(user.id, role="superuser")  # a row edited by hand
    with pytest.raises(AuthError, match="role 'superuser' is not one of viewer, member, admin"):
        authenticate(store, fresh)
    store.delete_user(user.id)
    with pytest.raises(AuthError, match="not valid"):
        authenticate(store, fresh)
    with pytest.raises(ValueError, match="role must be one of viewer, member, admin"):
        create_user(store, "bob", "superuser")
    with pytest.raises(ValueError, match="name"):
        create_user(store, "bad name!", "viewer")
    create_user(store, "bob", "viewer")
    with pytest.raises(ValueError, match="taken"):
        create_user(store, "bob", "admin")
    store.close()


def test_the_secret_is_compared_in_constant_time_even_for_unknown_accounts(tmp_path, monkeypatch):
    store = Store(f"sqlite:///{tmp_path / 'swarm.db'}")
    user, token = create_user(store, "ana", "admin")
    calls: list[tuple[bytes, bytes]] = []
    real = accounts.hmac.compare_digest

    def recording(a: bytes, b: bytes) -> bool:
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(accounts.hmac, "compare_digest", recording)
    authenticate(store, token)
    for bad in (token + "x", f"swarm_000000000000_{token.split('_', 2)[2]}", "garbage"):
        with pytest.raises(AuthError):
            authenticate(store, bad)
    # One comparison per check, of digests of one length: no early exit on a missing account.
    assert len(calls) == 4 and {len(a) for a, _ in calls} | {len(b) for _, b in calls} == {64}
    store.close()


def test_what_each_role_may_do():
    viewer, ana, admin = (
        Principal("v", "viewer"),
        Principal("ana", "member"),
        Principal("r", "admin"),
    )
    assert allowed(viewer, "read", None) and not allowed(viewer, "submit", None)
    assert not allowed(viewer, "change", "v")
    assert allowed(ana, "submit", None) and allowed(ana, "change", "ana")
    assert not allowed(ana, "change", "bob") and not allowed(ana, "change", None)
    assert allowed(admin, "change", "bob") and allowed(admin, "change", None)


def test_settings_take_accounts_or_a_token_and_refuse_exposure_without_either(capsys):
    ServiceSettings(host="0.0.0.0", accounts=True).check_exposure()
    with pytest.raises(ValueError, match="or enable accounts"):
        ServiceSettings(host="0.0.0.0").check_exposure()
    with pytest.raises(ValueError, match="not both"):
        ServiceSettings(accounts=True, token="long-enough-token").check_exposure()
    assert swarm(["serve", "--accounts", "--token", "long-enough-token", "--port", "0"]) == 2
    assert "not both" in capsys.readouterr().err


def test_the_admin_command_makes_lists_revokes_and_deletes_accounts(tmp_path, capsys):
    where = ["--data-dir", str(tmp_path / "runs")]
    assert swarm(["admin", "add-user", "ana", "--role", "admin", *where]) == 0
    token = capsys.readouterr().out.strip()
    assert token.startswith("swarm_")
    assert swarm(["admin", "add-user", "ana", *where]) == 2
    assert "taken" in capsys.readouterr().err
    assert swarm(["admin", "add-user", "bob", "--role", "superuser", *where]) == 2
    assert "invalid choice: 'superuser'" in capsys.readouterr().err
    assert swarm(["admin", "revoke", *where]) == 2
    assert "needs the account's name" in capsys.readouterr().err
    assert swarm(["admin", "revoke", "nobody", *where]) == 2
    assert "no account named 'nobody'" in capsys.readouterr().err
    assert swarm(["admin", "revoke", "ana", *where]) == 0
    assert swarm(["admin", "users", *where]) == 0
    listed = capsys.readouterr().out
    assert "ana" in listed and "admin" in listed and "revoked 20" in listed
    store = Store(f"sqlite:///{tmp_path / 'runs' / 'swarm.db'}")
    with pytest.raises(AuthError, match="revoked"):
        authenticate(store, token)
    assert swarm(["admin", "new-token", "ana", *where]) == 0
    assert authenticate(store, capsys.readouterr().out.strip()).role == "admin"
    assert swarm(["admin", "delete-user", "ana", *where]) == 0
    assert store.users() == []
    store.close()


# -- a real server with accounts -------------------------------------------------------------

ROLE_NAMES = {"viewer": "vic", "member": "ana", "other": "bob", "admin": "root"}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A server with accounts; a token per role (and a second member) made by `swarm admin`."""
    data_dir = tmp_path_factory.mktemp("accounts") / "runs"
    tokens = {}
    for key, name in ROLE_NAMES.items():
        role = "member" if key == "other" else key
        store = Store(f"sqlite:///{data_dir / 'swarm.db'}")
        tokens[key] = create_user(store, name, role)[1]
        store.close()
    server = Server(data_dir, env={"SWARM_ACCOUNTS": "true"})
    server.read_token = tokens["admin"]  # wait_for() reads as the admin
    server.start()
    try:
        yield server, tokens
    finally:
        server.stop()


def _as(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def test_every_route_family_needs_an_accounts_token(served):
    server, tokens = served
    run = httpx.post(
        f"{server.url}/runs",
        json={"config": small_run(name="mine", episodes=40)},
        headers=_as(tokens["member"]),
        timeout=60,
    )
    assert run.status_code == 201 and run.json()["owner"] == "ana"
    rid = run.json()["id"]
    reads = [
        "/runs",
        f"/runs/{rid}",
        f"/runs/{rid}/metrics",
        f"/runs/{rid}/checkpoints",
        f"/runs/{rid}/replays",
        "/presets",
        "/evaluations",
        "/crossplay",
        "/metrics",
    ]
    for path in reads:
        for token in (None, "swarm_nosuch_secret", tokens["viewer"] + "x"):
            r = httpx.get(server.url + path, headers=_as(token), timeout=60)
            assert r.status_code == 401, (path, token, r.text)
            assert r.headers["WWW-Authenticate"] == "Bearer"
        for role in ("viewer", "member", "admin"):
            r = httpx.get(server.url + path, headers=_as(tokens[role]), timeout=60)
            assert r.status_code == 200, (path, role, r.text)
    with httpx.stream("GET", f"{server.url}/runs/{rid}/events", timeout=60) as r:
        assert r.status_code == 401
    with httpx.stream(
        "GET", f"{server.url}/runs/{rid}/events", headers=_as(tokens["viewer"]), timeout=60
    ) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
    # Downloads too: a checkpoint file and a replay of the finished run.
    server.wait_for(rid, lambda r: r["state"] == "succeeded", timeout=240)
    listed = httpx.get(
        f"{server.url}/runs/{rid}/checkpoints", headers=_as(tokens["viewer"]), timeout=60
    ).json()["data"]
    assert listed
    episode = listed[-1]["episode"]
    for path in (listed[-1]["url"], f"/runs/{rid}/replays/{episode}?format=json"):
        assert httpx.get(server.url + path, timeout=60).status_code == 401
        got = httpx.get(server.url + path, headers=_as(tokens["viewer"]), timeout=120)
        assert got.status_code == 200 and got.content, path
    for path in ("/healthz", "/"):  # probes and the dashboard's page stay open
        assert httpx.get(server.url + path, timeout=60).status_code == 200
    # ... but the health check shows how many runs there are only to an account.
    assert httpx.get(f"{server.url}/healthz", timeout=60).json()["runs"] == {}
    seen = httpx.get(f"{server.url}/healthz", headers=_as(tokens["viewer"]), timeout=60)
    assert seen.json()["runs"]["succeeded"] >= 1
    spec = httpx.get(f"{server.url}/openapi.json", headers=_as(tokens["viewer"]), timeout=60)
    runs_get = spec.json()["paths"]["/runs"]["get"]
    assert runs_get["security"] and "401" in runs_get["responses"]


def test_roles_decide_who_submits_stops_and_scales(served, capsys):
    server, tokens = served
    body = {"config": small_run(name="long", episodes=100_000)}

    def post(path: str, role: str | None, **kw):
        return httpx.post(server.url + path, headers=_as(tokens.get(role)), timeout=60, **kw)

    assert post("/runs", None, json=body).status_code == 401
    refused = post("/runs", "viewer", json=body)
    assert refused.status_code == 403 and "may only read" in refused.json()["detail"]
    anas = post("/runs", "member", json=body).json()
    bobs = post("/runs", "other", json=body).json()
    assert (anas["owner"], bobs["owner"]) == ("ana", "bob")
    ana_id, bob_id = anas["id"], bobs["id"]
    server.wait_for(ana_id, lambda r: r["state"] == "running", timeout=240)
    evaluation = {
        "policy_a": {"kind": "scripted", "name": "greedy"},
        "policy_b": {"kind": "scripted", "name": "random"},
        "episodes": 2,
        "scenario": {"n_red": 2, "n_blue": 2, "max_steps": 30},
    }
    assert post("/evaluations", "viewer", json=evaluation).status_code == 403
    assert post("/evaluations", "member", json=evaluation).status_code == 202
    assert post("/crossplay", "viewer", json={"policies": []}).status_code == 403
    for path in (f"/runs/{ana_id}/stop", f"/runs/{ana_id}/scale"):
        kw = {"json": {"workers": 1}} if path.endswith("scale") else {}
        assert post(path, None, **kw).status_code == 401
        assert post(path, "viewer", **kw).status_code == 403
        other = post(path, "other", **kw)  # bob is a member, but not the run's owner
        assert other.status_code == 403 and "submitted by ana" in other.json()["detail"]
    assert post(f"/runs/{ana_id}/scale", "member", json={"workers": 1}).status_code == 202
    assert post(f"/runs/{bob_id}/stop", "admin").status_code == 202  # an admin stops any run
    assert post(f"/runs/{ana_id}/stop", "member").status_code == 202
    assert post("/runs/nosuchrun/stop", "member").status_code == 404
    # The CLI client sends the token on reads too.
    assert swarm(["runs", "--server", server.url, "--token", tokens["viewer"]]) == 0
    assert ana_id in capsys.readouterr().out
    assert swarm(["runs", "--server", server.url]) == 2  # refused: no token
    assert "401" in capsys.readouterr().err


def test_a_revoked_token_is_refused_at_once(served, capsys):
    server, tokens = served
    where = ["--data-dir", str(server.data_dir)]
    assert swarm(["admin", "add-user", "temp", "--role", "viewer", *where]) == 0
    token = capsys.readouterr().out.strip()
    assert httpx.get(f"{server.url}/runs", headers=_as(token), timeout=60).status_code == 200
    assert swarm(["admin", "revoke", "temp", *where]) == 0
    r = httpx.get(f"{server.url}/runs", headers=_as(token), timeout=60)
    assert r.status_code == 401 and "revoked" in r.json()["detail"]
    assert swarm(["admin", "delete-user", "temp", *where]) == 0
    r = httpx.get(f"{server.url}/runs", headers=_as(token), timeout=60)
    assert r.status_code == 401 and "not valid" in r.json()["detail"]
