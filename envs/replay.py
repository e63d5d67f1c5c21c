"""Record one battle and export it: a Tacview ACMI flight recording and an animated GIF.

    replay = record_battle(cfg, red_policy, blue_policy, seed=7)
    replay.summary()          # {"steps": 63, "outcome": {"red": "win", ...}, ...}
    write_acmi(replay, "battle-7.acmi")
    write_gif(replay, "battle-7.gif")

A policy is ``policy(state, cfg, team, rng) -> (B, n_team, 3)`` actions in [-1, 1] with
``team`` ``"red"`` or ``"blue"`` (the signature of ``envs.scripted.make_policy``).

Recording
---------
``record_battle`` runs one battle (B = 1) with ``core.step(..., autoreset=False)`` until it is
over.  The spawn comes from ``prng.keys_from_seed(seed, 1)`` (the same key as battle 0 of a
batch seeded with ``seed``) and the policies draw from ``np.random.default_rng(seed)``, so a
seed fixes the whole battle.  Per-UAV arrays of the :class:`Replay` are stacked over time with
shape ``(T + 1, A, ...)``: index 0 is the spawn and index ``k`` the state after step ``k``.
``shots[k]`` and ``deaths[k]`` list what happened *during* step ``k`` (so both are empty at
``k = 0``); a UAV that dies in step ``k`` is still drawn at its last position in frame ``k``.

Tacview ACMI 2.2 (text)
-----------------------
* Header ``FileType=text/acmi/tacview`` and ``FileVersion=2.2``, then global (object ``0``)
  properties: a fixed ``ReferenceTime`` (so equal replays give byte-equal files),
  ``ReferenceLongitude`` / ``ReferenceLatitude`` (default 30 W 30 N, open Atlantic), ``Title``,
  ``DataSource``, ``Author`` and ``Comments``.
* A frame ``#<seconds>`` per recorded state, ``k * dt`` after the reference time.
* Positions: the arena is laid flat around the reference point (local equirectangular
  projection on a sphere of radius 6 371 008.8 m: north metres to latitude, east metres to
  longitude scaled by 1 / cos(reference latitude)).  As ACMI specifies, ``T=`` longitudes and
  latitudes are offsets from the reference, in degrees.  Every UAV flies at a fixed altitude
  (1000 m by default), so ``T=lon|lat|alt|roll|pitch|yaw`` has pitch 0, roll in degrees
  (positive right wing down, as in the core and in Tacview) and yaw the compass heading in
  degrees clockwise from north.  ``TAS`` carries the airspeed (m/s) and ``Jammer`` (a custom
  property, shown in Tacview's raw telemetry) is ``1`` while the jammer is on.
* Object ids are hexadecimal without prefix: UAV ``i`` is ``100 + i`` (hex), missiles count up
  from ``10000`` (hex).  A UAV's first line also sets ``Type=Air+FixedWing``, ``Name`` (e.g.
  ``red_0``), ``Coalition=Red|Blue`` and ``Color=Red|Blue``; with UAV types
  (``ScenarioConfig.uav_types``, more than one flying) also ``ShortName`` = its type (e.g.
  ``scout``), which Tacview shows as the object's label.
* A missile fired in step ``k`` (the core resolves it within the step) is a short-lived
  ``Type=Weapon+Missile`` object with ``Parent`` = the shooter: created in frame ``k - 1`` at
  the shooter, moved in frame ``k`` onto the target, then removed, so Tacview shows it fly
  during the step.  Frame ``k`` also gets ``0,Event=Message|<shooter>|<target>|...`` naming the
  shot and whether it hit.
* A UAV destroyed in step ``k`` (missile, collision or leaving the arena) gets its last ``T=``
  in frame ``k``, then ``0,Event=Destroyed|<id>|`` and a ``Message`` with the cause, then the
  removal ``-<id>``.  The final frame ends with a ``Bookmark`` event stating the result.

GIF
---
``write_gif`` draws every recorded state with ``envs.render.draw_frame`` (teams in red and
blue, jammer bubbles, this step's shots as lines, wrecks as grey crosses), quantises all frames
to one shared palette and writes a looping GIF at ``fps`` with the final frame held 2 s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from envs import core, prng
from envs.config import ScenarioConfig
from envs.policy import Policy, joint_actions
from envs.rewards import DRAW, LOSS, WIN
from envs.state import DEATH_CAUSES, BattleState

__all__ = [
    "Policy",
    "Replay",
    "record_battle",
    "write_acmi",
    "write_gif",
    "acmi_text",
]

Shot = tuple[int, int, bool]  # (shooter, target, hit) agent indices
Death = tuple[int, str]  # (agent, cause): "missile", "collision" or "boundary"

OUTCOME_NAMES = {WIN: "win", DRAW: "draw", LOSS: "loss"}
TEAMS = ("red", "blue")

EARTH_RADIUS = 6_371_008.8  # metres, mean radius
DEFAULT_REFERENCE = (-30.0, 30.0)  # (longitude, latitude) degrees: open Atlantic
DEFAULT_REFERENCE_TIME = "2024-01-01T12:00:00Z"
UAV_ID_BASE = 0x100
MISSILE_ID_BASE = 0x10000


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Replay:
    """One recorded battle.  Arrays are ``(T + 1, A, ...)``, index 0 being the spawn."""

    cfg: ScenarioConfig  # the resolved scenario (including any max_steps override)
    seed: int
    key: int  # the battle's random key
    pos: np.ndarray  # (T+1, A, 2) float64, metres, x east, y north
    heading: np.ndarray  # (T+1, A) float64, radians from north, clockwise
    roll: np.ndarray  # (T+1, A) float64, radians, positive = right wing down
    speed: np.ndarray  # (T+1, A) float64, m/s
    alive: np.ndarray  # (T+1, A) bool
    jam_on: np.ndarray  # (T+1, A) bool
    jammed: np.ndarray  # (T+1, A) bool
    missiles: np.ndarray  # (T+1, A) int32, missiles left
    kills: np.ndarray  # (T+1, A) int32, credited missile hits so far
    death_cause: np.ndarray  # (T+1, A) int8, envs.state codes
    shots: tuple[tuple[Shot, ...], ...]  # (T+1,) shots fired during step k; shots[0] == ()
    deaths: tuple[tuple[Death, ...], ...]  # (T+1,) UAVs destroyed during step k
    outcome: tuple[int, int]  # (red, blue): +1 win, 0 draw, -1 loss

    @property
    def steps(self) -> int:
        """T, the number of steps the battle lasted."""
        return int(self.pos.shape[0]) - 1

    @property
    def n_agents(self) -> int:
        return int(self.pos.shape[1])

    @property
    def names(self) -> tuple[str, ...]:
        return core.tables(self.cfg).names

    @property
    def times(self) -> np.ndarray:
        """(T+1,) seconds since the spawn of each recorded state."""
        return np.arange(self.steps + 1) * self.cfg.dt

    def team(self, agent: int) -> str:
        return "red" if agent < self.cfg.n_red else "blue"

    def as_states(self) -> BattleState:
        """The recorded frames as one BattleState whose *battle* axis is time (for drawing).

        Per-UAV fields are the recorded ones; the pairwise sensing (links, team pictures,
        ranges) is recomputed from the recorded geometry with true ranges, and the fire-control
        locks, which are not recorded, are zero.
        """
        t1 = self.pos.shape[0]
        built = core.build_state(
            self.cfg,
            self.pos,
            self.heading,
            speed=self.speed,
            roll=self.roll,
            alive=self.alive,
            missiles=self.missiles,
            jam_on=self.jam_on,
            keys=np.full(t1, self.key, dtype=np.uint64),
        )
        return dataclasses.replace(
            built,
            kills=self.kills,
            death_cause=self.death_cause,
            jammed=self.jammed,
            t=np.arange(t1, dtype=np.int32),
        )

    def summary(self) -> dict:
        """Plain-data summary: length, result, survivors, kills, losses by cause, shots.

        ``outcome`` maps each team to ``"win"``, ``"loss"`` or ``"draw"``; ``winner`` is the
        winning team or None; ``ended_by`` is ``"elimination"`` (a team was wiped out) or
        ``"time_limit"``; ``losses[team]`` counts the team's UAVs lost per cause.

        ``kills[team]`` counts enemies destroyed by that team's missiles (two missiles hitting
        the same UAV in one step make one kill); ``shots_hit`` counts every hit.
        """
        n = self.cfg.n_red
        sl = {"red": slice(0, n), "blue": slice(n, self.n_agents)}
        final = self.alive[-1]
        fired = {t: 0 for t in TEAMS}
        hit = {t: 0 for t in TEAMS}
        for step_shots in self.shots:
            for shooter, _, h in step_shots:
                fired[self.team(shooter)] += 1
                hit[self.team(shooter)] += int(h)
        losses = {t: {c: 0 for c in DEATH_CAUSES.values() if c != "alive"} for t in TEAMS}
        for step_deaths in self.deaths:
            for agent, cause in step_deaths:
                losses[self.team(agent)][cause] += 1
        outcome = {t: OUTCOME_NAMES[o] for t, o in zip(TEAMS, self.outcome, strict=True)}
        winner = next((t for t in TEAMS if outcome[t] == "win"), None)
        survivors = {t: int(final[sl[t]].sum()) for t in TEAMS}
        wiped = min(survivors.values()) == 0
        return {
            "seed": self.seed,
            "steps": self.steps,
            "duration_s": self.steps * self.cfg.dt,
            "team_size": {"red": self.cfg.n_red, "blue": self.cfg.n_blue},
            "outcome": outcome,
            "winner": winner,
            "ended_by": "elimination" if wiped else "time_limit",
            "survivors": survivors,
            "kills": {"red": losses["blue"]["missile"], "blue": losses["red"]["missile"]},
            "losses": losses,
            "shots_fired": fired,
            "shots_hit": hit,
        }


# BattleState fields recorded per step (the per-UAV ones; pairwise sensing is not kept).
_RECORDED = (
    "pos",
    "heading",
    "roll",
    "speed",
    "alive",
    "jam_on",
    "jammed",
    "missiles",
    "kills",
    "death_cause",
)


def record_battle(
    cfg: ScenarioConfig,
    red_policy: Policy,
    blue_policy: Policy,
    seed: int,
    max_steps: int | None = None,
) -> Replay:
    """Fly one battle to its end and record it.

    ``max_steps``, when given, replaces the scenario's time limit (``cfg.max_steps``, validated
    like any config field); the battle still ends by the scenario's ``timeout_rule`` and the
    replay's ``cfg`` is the resolved scenario.
    """
    if max_steps is not None:
        cfg = ScenarioConfig.model_validate({**cfg.model_dump(), "max_steps": max_steps})
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    rng = np.random.default_rng(seed)
    state = core.reset_from_keys(cfg, prng.keys_from_seed(seed, 1))
    frames = {name: [getattr(state, name)[0].copy()] for name in _RECORDED}
    shots: list[tuple[Shot, ...]] = [()]
    deaths: list[tuple[Death, ...]] = [()]
    outcome: tuple[int, int] | None = None
    for _ in range(cfg.max_steps):
        actions = joint_actions(state, cfg, red_policy, blue_policy, rng)
        state, res = core.step(state, actions, cfg, autoreset=False)
        for name in _RECORDED:
            frames[name].append(getattr(state, name)[0].copy())
        shots.append(
            tuple(
                (int(i), int(res.target[0, i]), bool(res.hit[0, i]))
                for i in np.flatnonzero(res.fired[0])
            )
        )
        deaths.append(
            tuple(
                (int(i), DEATH_CAUSES[int(state.death_cause[0, i])])
                for i in np.flatnonzero(res.died[0])
            )
        )
        if res.done[0]:
            outcome = (int(res.outcome[0, 0]), int(res.outcome[0, 1]))
            break
    if outcome is None:  # cannot happen: the core ends every battle at cfg.max_steps
        raise RuntimeError(f"battle did not end within max_steps={cfg.max_steps}")
    arrays = {name: _frozen(np.stack(v)) for name, v in frames.items()}
    return Replay(
        cfg=cfg,
        seed=seed,
        key=int(state.key[0]),
        shots=tuple(shots),
        deaths=tuple(deaths),
        outcome=outcome,
        **arrays,
    )


# --------------------------------------------------------------------------------------------
# Tacview ACMI


def _fmt(x: float, digits: int) -> str:
    s = f"{x:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def _escape(text: str) -> str:
    """ACMI property values escape commas with a backslash; line breaks become spaces."""
    return text.replace(",", "\\,").replace("\n", " ")


def _event_text(text: str) -> str:
    return _escape(text.replace("|", "/"))


def _result_text(replay: Replay) -> str:
    s = replay.summary()
    surv = f"survivors red {s['survivors']['red']}, blue {s['survivors']['blue']}"
    if s["winner"] is None:
        return f"draw after {s['steps']} steps ({surv})"
    return f"{s['winner']} wins after {s['steps']} steps ({surv})"


def acmi_text(  # noqa: C901 - one branch per ACMI record kind, in the format's order
    replay: Replay,
    *,
    title: str | None = None,
    reference: tuple[float, float] = DEFAULT_REFERENCE,
    altitude: float = 1000.0,
    reference_time: str = DEFAULT_REFERENCE_TIME,
) -> str:
    """The ACMI 2.2 text of a replay (see the module docstring for the layout)."""
    ref_lon, ref_lat = float(reference[0]), float(reference[1])
    if not (-180.0 <= ref_lon <= 180.0 and -80.0 <= ref_lat <= 80.0):
        raise ValueError(
            f"reference must be (longitude in [-180, 180], latitude in [-80, 80]), got {reference}"
        )
    cfg, names = replay.cfg, replay.names
    t1, a = replay.pos.shape[:2]
    deg_per_m_lat = math.degrees(1.0 / EARTH_RADIUS)
    deg_per_m_lon = deg_per_m_lat / math.cos(math.radians(ref_lat))
    # Per-frame columns formatted up front (vectorised), joined per line below.
    lon = replay.pos[..., 0] * deg_per_m_lon
    lat = replay.pos[..., 1] * deg_per_m_lat
    roll = np.degrees(replay.roll)
    yaw = np.mod(np.degrees(replay.heading), 360.0)
    alt = _fmt(altitude, 2)
    ids = [f"{UAV_ID_BASE + i:x}" for i in range(a)]
    coalition = ["Red" if i < cfg.n_red else "Blue" for i in range(a)]
    kinds = cfg.agent_types if cfg.type_features else None
    if title is None:
        title = f"UAV swarm battle, seed {replay.seed}: {cfg.n_red} red vs {cfg.n_blue} blue"

    def t_prop(k: int, i: int) -> str:
        return (
            f"T={_fmt(lon[k, i], 7)}|{_fmt(lat[k, i], 7)}|{alt}|"
            f"{_fmt(roll[k, i], 1)}|0|{_fmt(yaw[k, i], 1)}"
        )

    def missile_t(k: int, shooter: int, target: int, *, arriving: bool) -> str:
        """The missile fired in step ``k``: at launch (the shooter in frame k - 1) or on
        arrival (the target in frame k), wings level, pointing from launch to arrival."""
        dx, dy = replay.pos[k, target] - replay.pos[k - 1, shooter]
        bearing = math.degrees(math.atan2(dx, dy)) % 360.0
        f, i = (k, target) if arriving else (k - 1, shooter)
        return f"T={_fmt(lon[f, i], 7)}|{_fmt(lat[f, i], 7)}|{alt}|0|0|{_fmt(bearing, 1)}"

    lines = [
        "FileType=text/acmi/tacview",
        "FileVersion=2.2",
        f"0,ReferenceTime={reference_time}",
        f"0,ReferenceLongitude={_fmt(ref_lon, 7)}",
        f"0,ReferenceLatitude={_fmt(ref_lat, 7)}",
        f"0,Title={_escape(title)}",
        "0,DataSource=uav-swarm envs.replay",
        "0,Author=uav-swarm",
        f"0,Comments={_escape(_result_text(replay) + f'; dt {cfg.dt:g} s; seed {replay.seed}')}",
    ]
    # Missile ids per (step, shot index), allocated in firing order.
    missile_ids: list[list[str]] = []
    next_missile = MISSILE_ID_BASE
    for step_shots in replay.shots:
        missile_ids.append([f"{next_missile + j:x}" for j in range(len(step_shots))])
        next_missile += len(step_shots)

    jam_prev = np.zeros(a, dtype=bool)
    for k in range(t1):
        lines.append(f"#{_fmt(k * cfg.dt, 6)}")
        died_now = {agent for agent, _ in replay.deaths[k]}
        for i in range(a):
            if not (replay.alive[k, i] or i in died_now):
                continue
            props = [t_prop(k, i), f"TAS={_fmt(replay.speed[k, i], 2)}"]
            jam = bool(replay.jam_on[k, i])
            if k == 0 or jam != jam_prev[i]:
                props.append(f"Jammer={int(jam)}")
            jam_prev[i] = jam
            if k == 0:
                props += [
                    "Type=Air+FixedWing",
                    f"Name={names[i]}",
                    f"Coalition={coalition[i]}",
                    f"Color={coalition[i]}",
                ]
                if kinds is not None:
                    props.append(f"ShortName={_escape(kinds[i])}")
            lines.append(f"{ids[i]}," + ",".join(props))
        # Missiles arriving this frame (fired during step k): onto the target, then gone.
        for (shooter, target, hit), mid in zip(replay.shots[k], missile_ids[k], strict=True):
            lines.append(f"{mid},{missile_t(k, shooter, target, arriving=True)}")
            verdict = "hit" if hit else "miss"
            text = f"{names[shooter]} fires at {names[target]}: {verdict}"
            lines.append(f"0,Event=Message|{ids[shooter]}|{ids[target]}|{_event_text(text)}")
        for mid in missile_ids[k]:
            lines.append(f"-{mid}")
        # Deaths of this step: destroyed, explained, removed.
        for agent, cause in replay.deaths[k]:
            killers = [names[s] for s, tg, h in replay.shots[k] if h and tg == agent]
            why = {
                "missile": f"shot down by {' and '.join(killers) or 'a missile'}",
                "collision": "destroyed in a collision",
                "boundary": "left the arena",
            }.get(cause, cause)
            lines.append(f"0,Event=Destroyed|{ids[agent]}|")
            lines.append(f"0,Event=Message|{ids[agent]}|{_event_text(f'{names[agent]} {why}')}")
            lines.append(f"-{ids[agent]}")
        # Missiles fired during the next step leave their shooter in this frame.
        if k + 1 < t1:
            for (shooter, target, _), mid in zip(
                replay.shots[k + 1], missile_ids[k + 1], strict=True
            ):
                lines.append(
                    f"{mid},{missile_t(k + 1, shooter, target, arriving=False)},"
                    f"Type=Weapon+Missile,Name=Missile,Parent={ids[shooter]},"
                    f"Coalition={coalition[shooter]},Color={coalition[shooter]}"
                )
    lines.append(f"0,Event=Bookmark|{_event_text(_result_text(replay))}")
    return "\n".join(lines) + "\n"


def write_acmi(
    replay: Replay,
    path: str | Path,
    *,
    title: str | None = None,
    reference: tuple[float, float] = DEFAULT_REFERENCE,
    altitude: float = 1000.0,
    reference_time: str = DEFAULT_REFERENCE_TIME,
) -> Path:
    """Write the replay as a Tacview ACMI 2.2 text file (UTF-8); returns the path."""
    path = Path(path)
    text = acmi_text(
        replay, title=title, reference=reference, altitude=altitude, reference_time=reference_time
    )
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# GIF


def write_gif(replay: Replay, path: str | Path, fps: float = 10, size: int = 512) -> Path:
    """Write the replay as a looping animated GIF of T + 1 frames; returns the path."""
    from envs.render import draw_frame

    if not 0 < fps <= 100:
        raise ValueError(f"fps must be > 0 and <= 100, got {fps}")
    if not 16 <= size <= 4096:
        raise ValueError(f"size must be between 16 and 4096, got {size}")
    path = Path(path)
    states = replay.as_states()
    rgb = [
        draw_frame(states, replay.cfg, battle=k, shots=list(replay.shots[k]), size=size)
        for k in range(replay.steps + 1)
    ]
    frames = _to_palette(rgb)
    frame_ms = max(20, round(1000.0 / fps))
    durations = [frame_ms] * (len(frames) - 1) + [max(frame_ms, 2000)]
    frames[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=frames[1:],
        duration=durations,
        loop=0,
        optimize=False,
    )
    return path


def _to_palette(rgb: list[np.ndarray]) -> list[Image.Image]:
    """Palette images of RGB frames: exact, on one shared palette, when all frames together use
    at most 256 colours (the usual case: flat fills, a few alpha blends); otherwise each frame
    is quantised to its own palette."""
    images = [Image.fromarray(a) for a in rgb]
    colours: set[tuple[int, ...]] = set()
    for im in images:
        counts = im.getcolors(maxcolors=256)
        if counts is None:
            colours = set()
            break
        colours.update(c for _, c in counts if isinstance(c, tuple))  # RGB: always tuples
        if len(colours) > 256:
            break
    if not colours or len(colours) > 256:
        return [
            im.quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
            for im in images
        ]
    table = np.array(sorted(colours), dtype=np.uint32)
    packed = (table[:, 0] << 16) | (table[:, 1] << 8) | table[:, 2]
    palette = table.astype(np.uint8).ravel().tolist()
    out = []
    for a in rgb:
        a32 = a.astype(np.uint32)
        index = np.searchsorted(packed, (a32[..., 0] << 16) | (a32[..., 1] << 8) | a32[..., 2])
        im = Image.fromarray(index.astype(np.uint8))  # mode "L"; putpalette makes it "P"
        im.putpalette(palette)
        out.append(im)
    return out
