"""A real PostgreSQL server for tests and benchmarks, from Debian's ``postgresql`` package.

    with PostgresServer() as pg:              # initdb in a fresh folder, postgres on loopback
        url = pg.database("case1")            # a new, empty database: its postgresql:// URL

The Makefile installs the package where it is missing.  The server listens on 127.0.0.1 at a
free port and on a socket in its own folder; as root (CI) it runs as the ``postgres`` user,
since PostgreSQL refuses to run as root.  ``available()`` says whether the binaries are here:
outside CI a test without them is skipped, in CI (``CI=true``) it fails.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from types import TracebackType

import pytest

# What the store runs on, as the tests parametrize it.
DATABASES = ("sqlite", "postgresql")

USER = "swarm"
PASSWORD = "swarm-test-password"


def binaries() -> Path | None:
    """The folder of ``initdb``, ``pg_ctl`` and ``postgres``: on PATH, else Debian's newest."""
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent
    versions = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=_version)
    return Path(versions[-1]).parent if versions else None


def _version(path: str) -> float:
    try:
        return float(Path(path).parent.parent.name)
    except ValueError:
        return 0.0


def available() -> bool:
    """Whether a PostgreSQL server can be started here."""
    return binaries() is not None


def require() -> None:
    """Skip the calling test without PostgreSQL, except in CI, where that is a failure."""
    if available():
        return
    message = "PostgreSQL is not installed (Debian's postgresql package; make test installs it)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(message)
    pytest.skip(message)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class PostgresServer:
    """``initdb`` plus ``postgres`` in a temporary folder, stopped (and the folder removed)
    on exit."""

    def __init__(self) -> None:
        bin_dir = binaries()
        if bin_dir is None:
            raise RuntimeError("PostgreSQL is not installed (initdb not found)")
        self.bin = bin_dir
        self.port = _free_port()
        self.root = Path(tempfile.mkdtemp(prefix="swarm-pg-"))
        self.data = self.root / "data"
        self.log = self.root / "server.log"
        self.proc: subprocess.Popen[bytes] | None = None
        # PostgreSQL refuses root: run it as the package's system user, owning the folder.
        self.user = "postgres" if os.geteuid() == 0 else None
        if self.user is not None:
            entry = pwd.getpwnam(self.user)
            os.chown(self.root, entry.pw_uid, entry.pw_gid)

    def _run(self, *args: str, input_text: str | None = None) -> None:
        subprocess.run(
            args,
            check=True,
            capture_output=True,
            input=input_text.encode() if input_text is not None else None,
            user=self.user,
            cwd=self.root,
        )

    def start(self) -> PostgresServer:
        """Create the cluster (password login for ``USER``) and start the server."""
        pwfile = self.root / "pw"
        pwfile.write_text(PASSWORD)
        if self.user is not None:
            entry = pwd.getpwnam(self.user)
            os.chown(pwfile, entry.pw_uid, entry.pw_gid)
        self._run(
            str(self.bin / "initdb"),
            "-D",
            str(self.data),
            "-U",
            USER,
            f"--pwfile={pwfile}",
            "--auth=scram-sha-256",
            "-E",
            "UTF8",
            "--no-sync",
        )
        self.proc = subprocess.Popen(
            [
                str(self.bin / "postgres"),
                "-D",
                str(self.data),
                "-p",
                str(self.port),
                "-h",
                "127.0.0.1",
                "-k",
                str(self.root),
                "-c",
                "fsync=off",
                "-c",
                "max_connections=300",
            ],
            stdout=self.log.open("ab"),
            stderr=subprocess.STDOUT,
            user=self.user,
            cwd=self.root,
        )
        self._wait_ready()
        return self

    def _wait_ready(self, timeout: float = 60.0) -> None:
        import psycopg

        deadline = time.monotonic() + timeout
        while True:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"postgres exited: {self.log.read_text()[-2000:]}")
            try:
                psycopg.connect(self.dsn("postgres"), connect_timeout=2).close()
                return
            except psycopg.OperationalError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def dsn(self, database: str) -> str:
        """The libpq connection string of one database."""
        return f"postgresql://{USER}:{PASSWORD}@127.0.0.1:{self.port}/{database}"

    def database(self, name: str) -> str:
        """Create the database ``name`` (empty) and return its ``postgresql://`` URL."""
        import psycopg

        with psycopg.connect(self.dsn("postgres"), autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.dsn(name)

    def stop(self) -> None:
        """Stop the server (fast shutdown) and remove its folder."""
        if self.proc is not None and self.proc.poll() is None:
            # SIGINT: PostgreSQL's fast shutdown (SIGTERM waits for every client to leave).
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        shutil.rmtree(self.root, ignore_errors=True)

    def __enter__(self) -> PostgresServer:
        return self.start()

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def new_database(request: pytest.FixtureRequest, kind: str, folder: Path) -> str:
    """The URL of a new, empty database of ``kind`` (``DATABASES``): a SQLite file in
    ``folder``, or a database named after the requesting test on the session's server."""
    if kind == "sqlite":
        return f"sqlite:///{folder / 'db' / 'swarm.db'}"
    name = "t_" + "".join(c if c.isalnum() else "_" for c in request.node.name)[-50:].lower()
    return request.getfixturevalue("postgres").database(name)
