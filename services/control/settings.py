"""The control plane's settings, read from the environment (``SWARM_*``) or given directly.

    SWARM_HOST=0.0.0.0 SWARM_TOKEN=s3cret swarm serve      # a cluster head, token required
    SWARM_RAY_ADDRESS=auto swarm serve                     # join the local `ray start` cluster
    SWARM_DATABASE_URL=postgresql://swarm:pw@db/swarm swarm serve   # a shared database

With no Ray address (and no ``RAY_ADDRESS``) the control plane starts an embedded local Ray in
its own process: runs then live as long as it does, and are suspended with a final checkpoint
when it shuts down and resumed when it starts again.  With an address, runs live on the
cluster and a restarted control plane reattaches to them.
"""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from services.control.database import URL_FORMS, parse_database_url

LOOPBACK_NAMES = ("localhost",)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (a loopback name or address)."""
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class ServiceSettings(BaseSettings):
    """Where the control plane listens, which Ray and database it uses, who may change things."""

    model_config = SettingsConfigDict(env_prefix="SWARM_", frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", min_length=1, description="Address the HTTP server binds to")
    port: int = Field(8000, ge=0, le=65535, description="TCP port of the HTTP server (0: any free)")
    ray_address: str | None = Field(
        None,
        description="Ray cluster to use (auto, HOST:PORT, ray://...); None: RAY_ADDRESS or an "
        "embedded local Ray",
    )
    data_dir: Path = Field(Path("runs"), description="Folder holding one sub-folder per run")
    database_url: str | None = Field(
        None,
        description=f"The database: {URL_FORMS}; None: SQLite in DATA_DIR/swarm.db",
    )
    token: str | None = Field(
        None,
        min_length=8,
        description="Bearer token required by every request that changes something",
    )
    accounts: bool = Field(
        False,
        description="Accounts with roles (swarm admin users ...): every route but /healthz and "
        "the dashboard page needs an account's token",
    )
    max_active_runs: int = Field(
        4,
        ge=0,
        le=1000,
        description="Runs training at once (more wait as pending); 0 pauses admission: the "
        "running runs go on and every new one waits",
    )
    poll_interval_s: float = Field(
        0.2, ge=0.01, le=10.0, description="Seconds between polls of the runs' hosts"
    )
    eval_cpus: float = Field(
        1.0, ge=0.0, le=64.0, description="Ray CPUs reserved by each evaluation task"
    )

    @field_validator("database_url")
    @classmethod
    def _supported(cls, url: str | None) -> str | None:
        if url is not None:
            parse_database_url(url)  # raises with the allowed forms
        return url

    @property
    def database(self) -> str:
        """The database URL: the one given, else SQLite in the data folder."""
        return self.database_url or f"sqlite:///{self.data_dir / 'swarm.db'}"

    @property
    def resolved_ray_address(self) -> str | None:
        """The Ray cluster to join: the setting, else ``RAY_ADDRESS``, else None (embedded)."""
        return self.ray_address or os.environ.get("RAY_ADDRESS") or None

    def check_exposure(self) -> None:
        """Refuse to listen beyond loopback without a token or accounts (anyone could start
        runs), and refuse the shared token beside accounts (one way to say who may)."""
        if self.accounts and self.token:
            raise ValueError(
                "set either a token (one shared secret) or accounts (a token per user), not both"
            )
        if not is_loopback(self.host) and not self.token and not self.accounts:
            raise ValueError(
                f"host {self.host!r} is not a loopback address: set a token (SWARM_TOKEN) "
                "or enable accounts (SWARM_ACCOUNTS=true) before exposing the control plane, "
                "or bind to 127.0.0.1"
            )
