"""Recorded battles (envs.replay): recording, summary, Tacview ACMI and GIF export."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from PIL import Image, ImageSequence

from envs import core, prng
from envs.config import ScenarioConfig
from envs.geometry import wrap_angle
from envs.policy import joint_actions
from envs.replay import (
    DEFAULT_REFERENCE,
    EARTH_RADIUS,
    Replay,
    record_battle,
    write_acmi,
    write_gif,
)
from envs.state import DEATH_CAUSES

pytestmark = pytest.mark.in_process

CFG = ScenarioConfig(n_red=3, n_blue=3, max_steps=80)


# Policies with the envs.scripted signature: policy(state, cfg, team, rng) -> (B, n_team, 3).
def chase(state, cfg, team, rng):
    """Pure pursuit of the nearest live enemy (true positions), full thrust, jammer off."""
    n = cfg.n_red
    own, foe = (slice(0, n), slice(n, None)) if team == "red" else (slice(n, None), slice(0, n))
    d = state.pos[:, None, foe, :] - state.pos[:, own, None, :]  # (B, own, foe, 2)
    dist = np.where(state.alive[:, None, foe], np.linalg.norm(d, axis=-1), np.inf)
    j = np.argmin(dist, axis=-1)
    tgt = np.take_along_axis(d, j[..., None, None], axis=2)[:, :, 0]
    err = wrap_angle(np.arctan2(tgt[..., 0], tgt[..., 1]) - state.heading[:, own])
    want = np.clip(2.0 * err, -1.0, 1.0) * math.radians(cfg.max_roll)
    step = math.radians(cfg.max_roll_rate) * cfg.dt
    out = np.empty((*err.shape, 3))
    out[..., 0] = np.clip((want - state.roll[:, own]) / step, -1.0, 1.0)
    out[..., 1] = 1.0
    out[..., 2] = -1.0
    return out


def jittery(state, cfg, team, rng):
    """Chase with random roll noise and a random jammer: exercises the rng and jam_on."""
    act = chase(state, cfg, team, rng)
    act[..., 0] = np.clip(act[..., 0] + rng.normal(0.0, 0.3, act.shape[:2]), -1.0, 1.0)
    act[..., 2] = rng.uniform(-1.0, 1.0, act.shape[:2])
    return act


def flee(state, cfg, team, rng):
    """Turn for the own edge of the arena and fly out of it."""
    n = cfg.n_red
    own = slice(0, n) if team == "red" else slice(n, None)
    goal = -math.pi / 2 if team == "red" else math.pi / 2
    err = wrap_angle(goal - state.heading[:, own])
    out = np.zeros((*err.shape, 3))
    out[..., 0] = np.clip(3.0 * err - 2.0 * state.roll[:, own], -1.0, 1.0)
    out[..., 1] = 1.0
    out[..., 2] = -1.0
    return out


def _eventful(cfg: ScenarioConfig = CFG) -> Replay:
    """The first seed whose battle has at least two deaths, a missile hit and a miss."""
    for seed in range(40):
        r = record_battle(cfg, chase, jittery, seed)
        hits = [h for s in r.shots for _, _, h in s]
        if any(hits) and not all(hits) and sum(len(d) for d in r.deaths) >= 2:
            return r
    raise AssertionError("no seed in 0..39 gave a battle with two deaths, a hit and a miss")


@pytest.fixture(scope="module")
def replay() -> Replay:
    return _eventful()


# --------------------------------------------------------------------------------------------
# Recording


def test_shapes_and_alignment(replay: Replay) -> None:
    t1, a = replay.steps + 1, CFG.n_agents
    assert replay.pos.shape == (t1, a, 2)
    for name in ("heading", "roll", "speed", "alive", "jam_on", "jammed", "missiles", "kills"):
        assert getattr(replay, name).shape == (t1, a), name
    assert replay.alive.dtype == bool and replay.jam_on.dtype == bool
    assert len(replay.shots) == len(replay.deaths) == t1
    assert replay.shots[0] == () and replay.deaths[0] == ()
    assert replay.alive[0].all()
    assert 1 <= replay.steps <= CFG.max_steps
    assert not replay.pos.flags.writeable


def test_deaths_match_alive_transitions(replay: Replay) -> None:
    assert not (replay.alive[1:] & ~replay.alive[:-1]).any(), "nobody comes back to life"
    for k in range(1, replay.steps + 1):
        died = np.flatnonzero(replay.alive[k - 1] & ~replay.alive[k])
        assert sorted(a for a, _ in replay.deaths[k]) == died.tolist()
        for agent, cause in replay.deaths[k]:
            assert cause == DEATH_CAUSES[int(replay.death_cause[k, agent])]
            if cause == "missile":
                assert any(t == agent and h for _, t, h in replay.shots[k])
    fired = sum(len(s) for s in replay.shots)
    assert fired == int((replay.missiles[0] - replay.missiles[-1]).sum())


def test_initial_state_is_the_seeded_spawn(replay: Replay) -> None:
    spawn = core.reset_from_keys(CFG, prng.keys_from_seed(replay.seed, 1))
    np.testing.assert_array_equal(replay.pos[0], spawn.pos[0])
    np.testing.assert_array_equal(replay.heading[0], spawn.heading[0])
    assert replay.key == int(spawn.key[0])


def test_deterministic_for_a_seed(replay: Replay) -> None:
    again = record_battle(CFG, chase, jittery, replay.seed)
    for name in ("pos", "heading", "roll", "speed", "alive", "jam_on", "missiles"):
        np.testing.assert_array_equal(getattr(again, name), getattr(replay, name), err_msg=name)
    assert again.shots == replay.shots
    assert again.deaths == replay.deaths
    assert again.outcome == replay.outcome
    other = record_battle(CFG, chase, jittery, replay.seed + 1)
    assert not np.array_equal(other.pos[0], replay.pos[0])


def test_matches_the_core_stepped_by_hand(replay: Replay) -> None:
    rng = np.random.default_rng(replay.seed)
    state = core.reset_from_keys(CFG, prng.keys_from_seed(replay.seed, 1))
    for k in range(1, replay.steps + 1):
        actions = joint_actions(state, CFG, chase, jittery, rng)
        state, res = core.step(state, actions, CFG, autoreset=False)
        np.testing.assert_array_equal(state.pos[0], replay.pos[k])
        assert bool(res.done[0]) == (k == replay.steps)
    assert tuple(int(x) for x in res.outcome[0]) == replay.outcome


def test_summary_matches_the_recording(replay: Replay) -> None:
    s = replay.summary()
    names = {1: "win", 0: "draw", -1: "loss"}
    assert s["steps"] == replay.steps
    assert s["duration_s"] == pytest.approx(replay.steps * CFG.dt)
    assert s["outcome"] == {"red": names[replay.outcome[0]], "blue": names[replay.outcome[1]]}
    assert s["winner"] == {"win": "red", "loss": "blue", "draw": None}[s["outcome"]["red"]]
    n = CFG.n_red
    survivors = {"red": int(replay.alive[-1, :n].sum()), "blue": int(replay.alive[-1, n:].sum())}
    assert s["survivors"] == survivors
    if survivors["red"] != survivors["blue"] and CFG.timeout_rule == "survivors":
        better = "red" if survivors["red"] > survivors["blue"] else "blue"
        assert s["winner"] == better
    assert s["kills"]["red"] == s["losses"]["blue"]["missile"]
    assert s["kills"]["blue"] == s["losses"]["red"]["missile"]
    for team, lost in (("red", n - survivors["red"]), ("blue", CFG.n_blue - survivors["blue"])):
        assert sum(s["losses"][team].values()) == lost
    fired = int((replay.missiles[0] - replay.missiles[-1]).sum())
    assert s["shots_fired"]["red"] + s["shots_fired"]["blue"] == fired
    assert s["shots_hit"]["red"] + s["shots_hit"]["blue"] == int(replay.kills[-1].sum())
    assert 0 < s["shots_hit"]["red"] + s["shots_hit"]["blue"] < fired


def circle(state, cfg, team, rng):
    """Hard right turn forever: stays near its spawn, never meets anyone."""
    n = cfg.n_red if team == "red" else cfg.n_blue
    return np.tile([1.0, 0.0, -1.0], (state.n_battles, n, 1))


def test_leaving_the_arena_loses(tmp_path) -> None:
    # Turning round and flying out takes about 80 steps from the spawn strips: give it time.
    cfg = CFG.model_copy(update={"max_steps": 200})
    r = record_battle(cfg, circle, flee, 3)
    s = r.summary()
    assert s["outcome"] == {"red": "win", "blue": "loss"} and s["winner"] == "red"
    assert s["survivors"] == {"red": CFG.n_red, "blue": 0}
    assert s["losses"]["blue"] == {"missile": 0, "collision": 0, "boundary": CFG.n_blue}
    assert s["kills"] == {"red": 0, "blue": 0}
    assert r.steps < cfg.max_steps
    acmi = _parse_acmi(write_acmi(r, tmp_path / "flee.acmi").read_text(encoding="utf-8"))
    destroyed = [e for _, e in acmi["events"] if e.startswith("Destroyed|")]
    assert len(destroyed) == len(acmi["removals"]) == CFG.n_blue
    assert sum("left the arena" in e for _, e in acmi["events"]) == CFG.n_blue


def test_equal_survivors_at_the_time_limit_is_a_draw() -> None:
    s = record_battle(CFG, circle, circle, 0, max_steps=6).summary()
    assert s["steps"] == 6
    assert s["outcome"] == {"red": "draw", "blue": "draw"} and s["winner"] is None


def test_max_steps_overrides_the_time_limit() -> None:
    short = record_battle(CFG, chase, chase, 0, max_steps=4)
    assert short.cfg.max_steps == 4 and short.steps == 4
    assert short.summary()["steps"] == 4
    with pytest.raises(ValueError, match="max_steps"):
        record_battle(CFG, chase, chase, 0, max_steps=0)


def test_bad_policy_output_names_the_team() -> None:
    def wrong(state, cfg, team, rng):
        return np.zeros((1, 2, 3))

    with pytest.raises(ValueError, match="blue policy"):
        record_battle(CFG, chase, wrong, 0)


# --------------------------------------------------------------------------------------------
# Tacview ACMI

_PROP_SPLIT = re.compile(r"(?<!\\),")


def _parse_acmi(text: str) -> dict:
    """A line-by-line ACMI 2.2 reader, strict about what write_acmi promises."""
    lines = text.split("\n")
    assert lines[0] == "FileType=text/acmi/tacview"
    assert lines[1] == "FileVersion=2.2"
    assert lines[-1] == "", "file ends with a newline"
    glob: dict[str, str] = {}
    frames: list[float] = []
    objects: dict[str, dict] = {}  # id -> first properties, frames seen, removal frame
    events: list[tuple[int, str]] = []
    removals: list[tuple[int, str]] = []
    for line in lines[2:-1]:
        assert line, "no blank lines"
        if line.startswith("#"):
            frames.append(float(line[1:]))
            continue
        if line.startswith("-"):
            oid = line[1:]
            assert oid in objects and objects[oid]["removed"] is None, f"bad removal {line}"
            objects[oid]["removed"] = len(frames) - 1
            removals.append((len(frames) - 1, oid))
            continue
        oid, _, rest = line.partition(",")
        assert re.fullmatch(r"[0-9a-f]+", oid), f"object id {oid!r} is not lower-case hex"
        props = dict(p.split("=", 1) for p in _PROP_SPLIT.split(rest))
        if oid == "0":
            if "Event" in props:
                assert frames, "events belong to a frame"
                events.append((len(frames) - 1, props["Event"]))
            else:
                assert not frames, "global properties come before the first frame"
                glob.update(props)
            continue
        assert frames, "object lines belong to a frame"
        assert "T" in props, f"object line without T=: {line}"
        if oid not in objects:
            objects[oid] = {"first": props, "frames": [], "removed": None}
        obj = objects[oid]
        assert obj["removed"] is None, f"object {oid} updated after its removal"
        obj["frames"].append((len(frames) - 1, props["T"]))
    return {
        "globals": glob,
        "frames": frames,
        "objects": objects,
        "events": events,
        "removals": removals,
    }


@pytest.fixture(scope="module")
def acmi(replay: Replay, tmp_path_factory: pytest.TempPathFactory) -> dict:
    path = write_acmi(replay, tmp_path_factory.mktemp("acmi") / "battle.acmi")
    return _parse_acmi(path.read_text(encoding="utf-8"))


def test_acmi_header_and_frames(replay: Replay, acmi: dict) -> None:
    g = acmi["globals"]
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", g["ReferenceTime"])
    assert float(g["ReferenceLongitude"]) == DEFAULT_REFERENCE[0]
    assert float(g["ReferenceLatitude"]) == DEFAULT_REFERENCE[1]
    assert "Title" in g
    times = acmi["frames"]
    assert len(times) == replay.steps + 1
    assert all(b > a for a, b in zip(times, times[1:], strict=False)), "frame times increase"
    np.testing.assert_allclose(times, replay.times, atol=1e-6)


def test_acmi_objects(replay: Replay, acmi: dict) -> None:
    objects = acmi["objects"]
    uavs = {oid: o for oid, o in objects.items() if o["first"].get("Type") == "Air+FixedWing"}
    missiles = {oid: o for oid, o in objects.items() if o["first"].get("Type") == "Weapon+Missile"}
    assert len(uavs) == CFG.n_agents
    assert len(missiles) == sum(len(s) for s in replay.shots)
    assert len(uavs) + len(missiles) == len(objects)
    for o in objects.values():
        first = o["first"]
        assert first["Coalition"] in ("Red", "Blue") and first["Color"] == first["Coalition"]
        assert "Name" in first and first["T"]
    for i, name in enumerate(replay.names):
        o = next(o for o in uavs.values() if o["first"]["Name"] == name)
        assert o["first"]["Coalition"] == ("Red" if i < CFG.n_red else "Blue")
    fired = [(k, shot) for k, step in enumerate(replay.shots) for shot in step]
    uav_id = {o["first"]["Name"]: oid for oid, o in uavs.items()}
    in_order = sorted(missiles, key=lambda x: int(x, 16))
    for (k, (shooter, target, _)), oid in zip(fired, in_order, strict=True):
        o = missiles[oid]
        assert o["first"]["Parent"] == uav_id[replay.names[shooter]]
        (k0, launch), (k1, arrival) = o["frames"]
        assert (k0, k1) == (k - 1, k) and o["removed"] == k
        assert _metres(launch) == pytest.approx(tuple(replay.pos[k - 1, shooter]), abs=0.05)
        assert _metres(arrival) == pytest.approx(tuple(replay.pos[k, target]), abs=0.05)


def _metres(t: str) -> tuple[float, float]:
    """Invert a T= value's longitude/latitude offsets to arena metres."""
    lon, lat = (float(v) for v in t.split("|")[:2])
    lat0 = math.radians(DEFAULT_REFERENCE[1])
    return math.radians(lon) * EARTH_RADIUS * math.cos(lat0), math.radians(lat) * EARTH_RADIUS


def test_acmi_positions_invert_to_metres(replay: Replay, acmi: dict) -> None:
    for o in acmi["objects"].values():
        if o["first"].get("Type") != "Air+FixedWing":
            continue
        i = replay.names.index(o["first"]["Name"])
        for k, t in o["frames"]:
            _, _, alt, roll, pitch, yaw = (float(v) for v in t.split("|"))
            assert _metres(t) == pytest.approx(tuple(replay.pos[k, i]), abs=0.05)
            assert alt == 1000.0 and pitch == 0.0
            assert roll == pytest.approx(math.degrees(replay.roll[k, i]), abs=0.06)
            assert 0.0 <= yaw <= 360.0
            dyaw = (yaw - math.degrees(replay.heading[k, i]) + 180.0) % 360.0 - 180.0
            assert abs(dyaw) <= 0.06
        assert [k for k, _ in o["frames"]] == list(range(len(o["frames"])))


def test_acmi_every_death_is_destroyed_then_removed(replay: Replay, acmi: dict) -> None:
    ids = {o["first"]["Name"]: oid for oid, o in acmi["objects"].items()}
    destroyed = [(k, e.split("|")[1]) for k, e in acmi["events"] if e.startswith("Destroyed|")]
    deaths = [
        (k, ids[replay.names[a]]) for k in range(len(replay.deaths)) for a, _ in replay.deaths[k]
    ]
    assert deaths, "the test battle has deaths"
    assert sorted(destroyed) == sorted(deaths)
    removed = set(acmi["removals"])
    for k, oid in deaths:
        assert (k, oid) in removed
        assert acmi["objects"][oid]["removed"] == k
    for i, name in enumerate(replay.names):  # survivors stay until the end
        if replay.alive[-1, i]:
            assert acmi["objects"][ids[name]]["removed"] is None


def test_acmi_shot_messages(replay: Replay, acmi: dict) -> None:
    shots = [e for k, e in acmi["events"] if e.startswith("Message|") and " fires at " in e]
    assert len(shots) == sum(len(s) for s in replay.shots)
    hits = sum(1 for e in shots if e.endswith(": hit"))
    assert hits == sum(h for s in replay.shots for _, _, h in s)
    assert acmi["events"][-1][1].startswith("Bookmark|")


def test_acmi_is_deterministic(replay: Replay, tmp_path) -> None:
    a = write_acmi(replay, tmp_path / "a.acmi").read_bytes()
    b = write_acmi(record_battle(CFG, chase, jittery, replay.seed), tmp_path / "b.acmi")
    assert a == b.read_bytes()


def test_acmi_escapes_commas_in_the_title(replay: Replay, tmp_path) -> None:
    path = write_acmi(replay, tmp_path / "t.acmi", title="a, b")
    assert "0,Title=a\\, b\n" in path.read_text(encoding="utf-8")


# --------------------------------------------------------------------------------------------
# GIF


def test_gif_frames_size_and_colours(replay: Replay, tmp_path) -> None:
    path = write_gif(replay, tmp_path / "battle.gif", fps=20, size=160)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.size == (160, 160)
        assert im.n_frames == replay.steps + 1
        assert im.info.get("loop") == 0
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
    assert durations[0] == 50 and durations[-1] >= 2000

    def has(frame: np.ndarray, colour: tuple[int, int, int]) -> bool:
        return bool((frame == colour).all(axis=-1).any())

    red, blue = (220, 60, 60), (60, 120, 230)
    assert has(frames[0], red) and has(frames[0], blue)
    k_hit = next(k for k, s in enumerate(replay.shots) if any(h for _, _, h in s))
    assert has(frames[k_hit], (255, 230, 80)), "a hit is drawn as a yellow line"
    assert not has(frames[0], (255, 230, 80))


def test_gif_rejects_bad_arguments(replay: Replay, tmp_path) -> None:
    with pytest.raises(ValueError, match="fps"):
        write_gif(replay, tmp_path / "x.gif", fps=0)
    with pytest.raises(ValueError, match="size"):
        write_gif(replay, tmp_path / "x.gif", size=8)
