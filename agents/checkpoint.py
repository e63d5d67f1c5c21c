"""Checkpoint files: torch.save of plain tensors, numbers and strings, loaded weights-only.

Nothing in a checkpoint is a pickled object: ``torch.load(weights_only=True)`` refuses
anything else, so loading a checkpoint never runs code from it.  numpy arrays travel as
tensors with their dtype written beside them (torch has no uint64 arithmetic, so a uint64
array is stored as its int64 bit pattern).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents import run_folder
from envs.state import BattleState

FORMAT = 1


def pack_array(a: np.ndarray) -> dict[str, Any]:
    a = np.array(a, order="C")  # a copy; unlike ascontiguousarray it keeps 0-d arrays 0-d
    data = a.view(np.int64) if a.dtype == np.uint64 else a
    return {"dtype": str(a.dtype), "data": torch.from_numpy(data)}


def unpack_array(d: dict[str, Any]) -> np.ndarray:
    a = d["data"].numpy()
    return a.view(np.uint64) if d["dtype"] == "uint64" else a.astype(d["dtype"], copy=False)


def pack_arrays(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    return {k: pack_array(np.asarray(v)) for k, v in arrays.items()}


def unpack_arrays(packed: dict[str, Any]) -> dict[str, np.ndarray]:
    return {k: unpack_array(v) for k, v in packed.items()}


def pack_state(state: BattleState) -> dict[str, Any]:
    return pack_arrays({f.name: getattr(state, f.name) for f in dataclasses.fields(state)})


def unpack_state(packed: dict[str, Any]) -> BattleState:
    return BattleState(**unpack_arrays(packed))


def pack_rng(rng: np.random.Generator) -> str:
    return json.dumps(rng.bit_generator.state)


def unpack_rng(text: str) -> np.random.Generator:
    state = json.loads(text)
    bit_generator = getattr(np.random, state["bit_generator"])()
    bit_generator.state = state
    return np.random.Generator(bit_generator)


def save(payload: dict[str, Any], path: Path) -> Path:
    """Write atomically: a crash mid-write never leaves a truncated checkpoint behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"format": FORMAT, **payload}, tmp)
    os.replace(tmp, path)
    return path


def prune(directory: Path, keep: int, keep_every: int = 0) -> list[Path]:
    """Delete all but the newest ``keep`` checkpoints in ``directory`` (``keep`` 0: delete
    none); the deleted paths.

    With ``keep_every`` the first checkpoint at or after each positive multiple of it also
    stays (a distributed run checkpoints at the first episode count past its cadence, not on
    it), so a run keeps its training stages for cross-play.  Only ``ckpt-<episode>.pt``
    files are considered; a user's other files stay.
    """
    if keep <= 0 or not directory.is_dir():
        return []
    found = sorted(
        (e, p) for p in directory.iterdir() if (e := run_folder.episode_of(p)) is not None
    )
    stages: set[Path] = set()
    if keep_every > 0:
        firsts: dict[int, Path] = {}
        for e, p in found:
            if e >= keep_every:
                firsts.setdefault(e // keep_every, p)
        stages = set(firsts.values())
    doomed = [p for _, p in found[:-keep] if p not in stages]
    for p in doomed:
        p.unlink(missing_ok=True)
    return doomed


def load(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - a foreign or corrupt file: say so, no deep trace
        raise ValueError(f"{path} is not a readable checkpoint: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not a checkpoint of format {FORMAT}")
    return payload
