"""Top-down frames of a battle drawn with Pillow: the arena, each UAV as a coloured arrowhead,
jammer bubbles, missile shots and the wrecks of downed UAVs.

With UAV types (more than one flying) each UAV carries its type's initial beside it, a type
without missiles is drawn as an outline, and each jammer bubble has its own type's radius.

Screen y grows downward, so world (x, y) maps to pixel (x, -y); north is up.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw

from envs.config import ScenarioConfig
from envs.core import tables
from envs.state import BattleState

TEAM_COLOURS = ((220, 60, 60), (60, 120, 230))  # red, blue
_BACKGROUND = (18, 22, 30)
_GRID = (40, 46, 58)


def _to_px(xy: np.ndarray, half: float, size: int) -> np.ndarray:
    scale = (size - 1) / (2.0 * half)
    return np.stack([(xy[..., 0] + half) * scale, (half - xy[..., 1]) * scale], axis=-1)


def draw_frame(
    state: BattleState,
    cfg: ScenarioConfig,
    *,
    battle: int = 0,
    shots: list[tuple[int, int, bool]] | None = None,
    size: int = 512,
) -> np.ndarray:
    """RGB frame (size, size, 3) uint8 of one battle of ``state``.

    ``shots`` lists this step's missiles as (shooter, target, hit) agent indices.
    """
    half = cfg.arena_size / 2.0
    scale = (size - 1) / (2.0 * half)
    img = Image.new("RGB", (size, size), _BACKGROUND)
    draw = ImageDraw.Draw(img, "RGBA")
    for k in range(1, 6):  # a 500 m-ish grid, purely visual
        c = k * (size - 1) / 6
        draw.line([(c, 0), (c, size)], fill=_GRID)
        draw.line([(0, c), (size, c)], fill=_GRID)
    pos = _to_px(state.pos[battle], half, size)
    heading, alive = state.heading[battle], state.alive[battle]
    jam_on = state.jam_on[battle]
    n_red = cfg.n_red
    ac = tables(cfg).ac
    r_jam = np.broadcast_to(ac.jam_range, alive.shape) * scale
    unarmed = np.broadcast_to(ac.missiles, alive.shape) == 0
    labels = [t[0].upper() for t in cfg.agent_types] if cfg.type_features else None
    r_uav = max(4.0, size / 90)
    for i in range(pos.shape[0]):  # drawing, not simulation: a loop per UAV is fine here
        colour = TEAM_COLOURS[0 if i < n_red else 1]
        x, y = pos[i]
        if not alive[i]:
            d = r_uav * 0.8
            draw.line([(x - d, y - d), (x + d, y + d)], fill=(150, 150, 150), width=2)
            draw.line([(x - d, y + d), (x + d, y - d)], fill=(150, 150, 150), width=2)
            continue
        if jam_on[i]:
            r = r_jam[i]
            draw.ellipse(
                [x - r, y - r, x + r, y + r],
                outline=(*colour, 120),
                fill=(*colour, 25),
            )
        h = heading[i]
        fx, fy = math.sin(h), -math.cos(h)  # forward on screen
        rx, ry = -fy, fx
        tip = (x + fx * r_uav * 1.6, y + fy * r_uav * 1.6)
        left = (x - fx * r_uav + rx * r_uav, y - fy * r_uav + ry * r_uav)
        right = (x - fx * r_uav - rx * r_uav, y - fy * r_uav - ry * r_uav)
        if unarmed[i]:
            draw.polygon([tip, left, right], outline=colour, width=2)
        else:
            draw.polygon([tip, left, right], fill=colour)
        if labels is not None:
            draw.text((x + r_uav * 1.4, y - r_uav * 2.2), labels[i], fill=colour)
    for shooter, target, hit in shots or []:
        colour = (255, 230, 80) if hit else (200, 200, 200)
        draw.line([tuple(pos[shooter]), tuple(pos[target])], fill=colour, width=2 if hit else 1)
    t = int(state.t[battle])
    red_left = int(alive[:n_red].sum())
    blue_left = int(alive[n_red:].sum())
    draw.text(
        (6, 4),
        f"t={t:3d}  red {red_left}/{n_red}  blue {blue_left}/{cfg.n_blue}",
        fill=(230, 230, 230),
    )
    return np.asarray(img, dtype=np.uint8)
