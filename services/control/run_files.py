"""A run's files as the control plane serves them: checkpoints, and replays made on demand.

Names are looked up, never opened as given: a checkpoint name must match
``ckpt-NNNNNNNN.pt`` and resolve inside the run's ``checkpoints/`` folder; replays are
numbered by the checkpoint's episode and cached in ``replays/``.
"""

from __future__ import annotations

import re
import secrets
from pathlib import Path
from typing import Any

from agents import run_folder
from agents.run_config import RunConfig
from services.control.errors import InvalidInput, NotFound
from services.control.run_views import dumps
from services.control.schemas import ReplayFormat
from services.control.store import RunRecord, Store

REPLAY_FORMATS: dict[ReplayFormat, str] = {
    "acmi": "text/plain",
    "gif": "image/gif",
    "json": "application/json",
}


class RunFiles:
    """The checkpoints and replays of the runs in the store."""

    def __init__(self, store: Store) -> None:
        self.store = store

    def _row(self, run_id: str) -> RunRecord:
        row = self.store.run(run_id)
        if row is None:
            raise NotFound(f"run {run_id!r} not found")
        return row

    def checkpoints(self, run_id: str) -> list[dict[str, Any]]:
        """The run's checkpoints, oldest first: name, episode, size."""
        row = self._row(run_id)
        found = run_folder.by_episode(Path(row.out_dir))
        return [
            {"name": path.name, "episode": episode, "bytes": path.stat().st_size}
            for episode, path in found.items()
        ]

    def checkpoint_path(self, run_id: str, name: str) -> Path:
        """The file of checkpoint ``name`` of the run: never a path outside its folder."""
        row = self._row(run_id)
        folder = (Path(row.out_dir) / run_folder.CHECKPOINTS).resolve()
        if not re.fullmatch(run_folder.NAME_PATTERN[1:-1], name):
            raise NotFound(f"checkpoint names look like ckpt-NNNNNNNN.pt, got {name!r}")
        path = (folder / name).resolve()
        if path.parent != folder or not path.is_file():
            raise NotFound(f"run {run_id} has no checkpoint {name!r}")
        return path

    def replay(self, run_id: str, episode: int, fmt: str) -> Path:
        """A battle flown by the run's teams as of its checkpoint at ``episode``, cached."""
        from envs import replay as rp
        from services.jobs.policies import replay_json, run_team_policy

        if fmt not in REPLAY_FORMATS:
            raise InvalidInput(
                ("query", "format"), f"format must be one of {', '.join(REPLAY_FORMATS)}"
            )
        ckpt = self.checkpoint_path(run_id, run_folder.file_name(episode))
        row = self._row(run_id)
        folder = Path(row.out_dir) / run_folder.REPLAYS
        path = folder / f"replay-{episode:08d}.{fmt}"
        if path.is_file():
            return path
        run = RunConfig.model_validate(row.config)
        red = run_team_policy(run, "red", ckpt)
        blue = run_team_policy(run, "blue", ckpt)
        rec = rp.record_battle(run.scenario, red, blue, seed=episode)
        folder.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{secrets.token_hex(4)}.tmp")
        if fmt == "acmi":
            rp.write_acmi(rec, tmp, title=f"{run.name} at episode {episode}")
        elif fmt == "gif":
            rp.write_gif(rec, tmp.with_suffix(".gif"))
            tmp = tmp.with_suffix(".gif")
        else:
            tmp.write_text(dumps(replay_json(rec)), encoding="utf-8")
        tmp.replace(path)
        return path
