"""Logging for the ``swarm`` command: configured once, in ``services.cli.main``.

    SWARM_LOG_LEVEL=debug swarm serve               # or: swarm --log-level debug serve
    SWARM_LOG_FORMAT=json swarm serve               # one JSON object per line, for a collector

Every module logs to ``logging.getLogger(__name__)``; only this module installs a handler
(on the root logger, to stderr).  A record about one run carries its id as ``run_id``
(``logger.info(..., extra=run_extra(run_id))``): the JSON format writes it as a field, the
text format has it in the message.  Uvicorn's loggers are left unconfigured by the server
(``log_config=None``), so they go through the same handler.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from typing import Any, Literal

from pydantic_settings import BaseSettings, SettingsConfigDict

TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


class LogSettings(BaseSettings):
    """How ``swarm`` logs (``SWARM_LOG_LEVEL``, ``SWARM_LOG_FORMAT``)."""

    model_config = SettingsConfigDict(env_prefix="SWARM_LOG_", frozen=True, extra="ignore")

    level: Literal["debug", "info", "warning", "error"] = "info"
    format: Literal["text", "json"] = "text"


class JsonFormatter(logging.Formatter):
    """One JSON object per record: time, level, logger, message, run_id, traceback."""

    def format(self, record: logging.LogRecord) -> str:
        """The record as one JSON object: time, level, logger, message, run_id, traceback."""
        out: dict[str, Any] = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
        }
        run_id = getattr(record, "run_id", None)
        if run_id is not None:
            out["run_id"] = run_id
        if record.exc_info:
            out["traceback"] = self.formatException(record.exc_info)
        return json.dumps(out)


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Writes to ``sys.stderr`` as it is when a record comes, not as it was when installed
    (a test's captured stream, a redirected one)."""

    def __init__(self) -> None:
        super().__init__()

    @property  # type: ignore[override]
    def stream(self) -> Any:
        """The process's stderr now (pytest's capture replaces it)."""
        return sys.stderr

    @stream.setter
    def stream(self, _value: Any) -> None:
        """Ignored: the handler always writes to the current stderr."""
        pass


def run_extra(run_id: str) -> dict[str, str]:
    """The ``extra`` of a record about one run."""
    return {"run_id": run_id}


def configure(settings: LogSettings) -> None:
    """Install the one stderr handler on the root logger (again: replaced, not added)."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        if getattr(handler, "_swarm", False):
            root.removeHandler(handler)
    handler = _StderrHandler()
    handler._swarm = True  # type: ignore[attr-defined]
    handler.setFormatter(
        JsonFormatter() if settings.format == "json" else logging.Formatter(TEXT_FORMAT)
    )
    root.addHandler(handler)
    root.setLevel(settings.level.upper())
    # Alembic narrates every plugin and context at INFO; the store logs the migration itself.
    logging.getLogger("alembic").setLevel(max(root.level, logging.WARNING))
