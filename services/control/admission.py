"""What a submitted run must pass before it is stored: room on the cluster, readable files.

    checked = check_run(run, data_dir, cpus=8.0)   # InvalidInput names the field and range

A run's frozen teams and league members must name checkpoints inside the server's runs
folder (``RUN_ID/checkpoints/ckpt-NNNNNNNN.pt``): the server opens no other path a client
sends.  The stored config carries them as absolute paths (``stored_config``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from agents import run_folder
from agents.run_config import FrozenTeam, RunConfig
from agents.teams import check_league_run
from services.control.errors import Conflict, InvalidInput
from services.control.store import RunRecord
from services.runtime.coordinator import placeable_workers


def check_run(run: RunConfig, data_dir: Path, cpus: float) -> RunConfig:
    """Refuse what a cluster of ``cpus`` cannot place or the server must not read (a frozen
    checkpoint outside ``data_dir``); the run with its checkpoints as absolute paths."""
    most = placeable_workers(run, cpus)
    if run.distributed.workers > most:
        raise InvalidInput(
            ("body", "config", "distributed", "workers"),
            f"workers must be between 1 and {most} on this cluster ({cpus:g} CPUs, "
            f"{run.distributed.worker_cpus:g} per worker beside the learners), "
            f"got {run.distributed.workers}",
        )
    values = run.model_dump(mode="json")
    for team in ("red", "blue"):
        cfg = run.team(team)
        if isinstance(cfg, FrozenTeam):
            values[team]["checkpoint"] = str(frozen_path(data_dir, (team,), cfg.checkpoint))
    if run.league is not None:
        for k, member in enumerate(run.league.frozen):
            loc = ("blue", "frozen", k)
            values["blue"]["frozen"][k]["checkpoint"] = str(
                frozen_path(data_dir, loc, member.checkpoint)
            )
    resolved = RunConfig.model_validate(values)
    try:
        check_league_run(resolved)
    except ValueError as exc:
        raise InvalidInput(("body", "config", "blue", "frozen"), str(exc)) from None
    return resolved


def stored_config(run: RunConfig, data_dir: Path) -> dict[str, Any]:
    """The config as stored: frozen checkpoints as absolute paths (when they resolve)."""
    values = run.model_dump(mode="json")
    for team in ("red", "blue"):
        cfg = run.team(team)
        if isinstance(cfg, FrozenTeam):
            values[team]["checkpoint"] = str((data_dir / cfg.checkpoint).resolve())
    if run.league is not None:
        for k, member in enumerate(run.league.frozen):
            path = (data_dir / member.checkpoint).resolve()
            values["blue"]["frozen"][k]["checkpoint"] = str(path)
    return values


def same_submission(old: RunRecord, run: RunConfig, data_dir: Path) -> RunRecord:
    """``old``, the run made before for this submission id, if ``run`` is its config; a
    Conflict (409) if the id was used for another config."""
    if old.config not in (run.model_dump(mode="json"), stored_config(run, data_dir)):
        raise Conflict(
            f"submission_id {old.submission_id!r} was used for run {old.id} with another config"
        )
    return old


def frozen_path(data_dir: Path, where: tuple[str | int, ...], given: str) -> Path:
    """The checkpoint file a run names, refused unless it is one inside ``data_dir``."""
    path = (data_dir / given).resolve()
    if not path.is_relative_to(data_dir) or not re.fullmatch(
        run_folder.NAME_PATTERN[1:-1], path.name
    ):
        raise InvalidInput(
            ("body", "config", *where, "checkpoint"),
            "checkpoint must name a checkpoint inside the server's runs folder, as "
            f"RUN_ID/checkpoints/ckpt-NNNNNNNN.pt, got {given!r}",
        )
    if not path.is_file():
        raise InvalidInput(("body", "config", *where, "checkpoint"), f"no checkpoint at {given!r}")
    return path
