"""Heterogeneous UAV types: each type's own rules in the core, in observations, in the scripted
rungs, in learners, replays and frames, and the errors for a bad type list."""

import math

import numpy as np
import pytest

from agents.evaluate import LearnerPolicy
from agents.ppo_config import MAPPOConfig
from agents.run_config import RunConfig, preset
from agents.teams import make_learner, team_spec
from envs import core
from envs.aircraft import aircraft
from envs.config import MIXED_TYPES, ScenarioConfig, mixed_5v5
from envs.observations import features, mirror_signs, obs_dim, state_dim
from envs.render import draw_frame
from envs.replay import acmi_text, record_battle
from envs.scripted import make_policy
from tests.helpers import many, one_battle, straight

pytestmark = pytest.mark.in_process

SCOUT = {
    "name": "scout",
    "radar_range": 1400.0,
    "comm_range": 1200.0,
    "missiles": 0,
    "jammer": False,
    "v_max": 50.0,
    "max_thrust": 94.0,
    "max_roll": 40.0,
}
EW = {"name": "ew", "jam_range": 700.0, "missiles": 1, "v_max": 35.0}


def duel(red: dict | None, blue: dict | None, **fields) -> ScenarioConfig:
    """1 vs 1; each side of the given type (None: the scenario's own rules)."""
    types = [t for t in (red, blue) if t is not None]
    types = list({t["name"]: t for t in types}.values())
    team = lambda t: [{"type": t["name"], "count": 1}] if t else []  # noqa: E731
    return ScenarioConfig(
        n_red=1, n_blue=1, uav_types=types, red_team=team(red), blue_team=team(blue), **fields
    )


# --- the default stays the default ------------------------------------------------------


def random_play(cfg: ScenarioConfig, steps: int = 60, seed: int = 5):
    rng = np.random.default_rng(seed)
    state = core.reset(cfg, rng, 16)
    out = []
    for _ in range(steps):
        act = rng.uniform(-1, 1, size=(16, cfg.n_agents, 3))
        state, res = core.step(state, act, cfg)
        out.append((res.obs, res.reward, state.pos))
    return out


def test_one_declared_type_without_overrides_plays_exactly_the_default_scenario():
    typed = ScenarioConfig(
        uav_types=[{"name": "fighter"}],
        red_team=[{"type": "fighter", "count": 5}],
        blue_team=[{"type": "fighter", "count": 5}],
    )
    assert typed.type_names == ("fighter",) and typed.type_features == 0
    assert core.tables(typed).obs_dim == core.tables(ScenarioConfig()).obs_dim
    for (o1, r1, p1), (o2, r2, p2) in zip(
        random_play(typed), random_play(ScenarioConfig()), strict=True
    ):
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(p1, p2)


def test_aircraft_rules_are_floats_where_shared_and_per_uav_where_types_differ():
    ac = aircraft(ScenarioConfig())
    assert isinstance(ac.radar_range, float) and ac.max_roll == pytest.approx(math.radians(30))
    mixed = aircraft(mixed_5v5())
    np.testing.assert_array_equal(mixed.kind, [0, 0, 0, 1, 2] * 2)
    np.testing.assert_array_equal(
        mixed.radar_range, [800.0] * 4 + [1400.0] + [800.0] * 4 + [1400.0]
    )
    np.testing.assert_array_equal(mixed.missiles, [2, 2, 2, 1, 0] * 2)
    np.testing.assert_array_equal(mixed.jammer, [1, 1, 1, 1, 0] * 2)
    assert mixed.cos_attack == pytest.approx(math.cos(math.radians(30)))  # shared by all


# --- each type's rules in the core ------------------------------------------------------


def test_each_uavs_own_radar_range_decides_what_it_detects():
    cfg = duel(SCOUT, None, comm_range=0.0)
    s = one_battle(cfg, [(0, 0), (0, 1000.0)], [0.0, 180.0])
    assert s.picture[0, 0, 1]  # the scout's 1400 m radar sees blue at 1000 m
    assert not s.picture[0, 1, 0]  # blue's 800 m radar does not see the scout


def test_a_comm_link_needs_both_ends_in_range():
    cfg = ScenarioConfig(
        n_red=3,
        n_blue=1,
        uav_types=[SCOUT],
        red_team=[{"type": "scout", "count": 2}, {"type": "default", "count": 1}],
    )
    assert cfg.red_team and cfg.agent_types == ("scout", "scout", "default", "default")
    # Red 0 and red 1 are scouts (comm 1200), red 2 a default UAV (comm 700), all 900 m apart
    # in a line: scout-scout is linked, scout-default is not (the default cannot reach back).
    s = one_battle(cfg, [(0, 0), (900.0, 0), (-900.0, 0), (0, 1400.0)], [0.0] * 4)
    assert s.adjacency[0, 0, 1] and s.adjacency[0, 1, 0]
    assert not s.adjacency[0, 0, 2] and not s.adjacency[0, 2, 0]


def test_each_jammers_own_range_and_a_type_without_a_jammer_never_jams():
    cfg = ScenarioConfig(
        n_red=2,
        n_blue=2,
        uav_types=[EW, SCOUT],
        red_team=[{"type": "ew", "count": 1}, {"type": "scout", "count": 1}],
    )
    # Blue 0 sits 600 m from the red EW aircraft (bubble 700 m); blue 1 600 m from red's
    # scout, which has no jammer: its switch is ignored.
    s = one_battle(
        cfg,
        [(0, 0), (3000 / 2 - 100, 0), (0, 600.0), (1400.0 - 100, 600.0)],
        [0.0, 0.0, 180.0, 180.0],
    )
    act = straight(cfg, s)
    act[0, :2, 2] = 1.0
    s, _ = core.step(s, act, cfg, autoreset=False)
    assert s.jam_on[0].tolist() == [True, False, False, False]
    assert s.jammed[0].tolist() == [False, False, True, False]
    # A default 400 m bubble would not have reached blue 0.
    plain = ScenarioConfig(n_red=2, n_blue=2)
    p = one_battle(
        plain, [(0, 0), (1400.0, 0), (0, 600.0), (1300.0, 600.0)], [0.0, 0.0, 180.0, 180.0]
    )
    p, _ = core.step(p, act, plain, autoreset=False)
    assert not p.jammed[0, 2]


def test_speeds_missiles_and_turn_limits_follow_the_type():
    cfg = duel(SCOUT, EW)
    s = core.reset(cfg, np.random.default_rng(0), 4)
    np.testing.assert_array_equal(s.missiles, [[0, 1]] * 4)
    act = straight(cfg, s, thrust=1.0)
    act[..., 0] = 1.0  # full roll command
    for _ in range(60):
        s, _ = core.step(s, act, cfg, autoreset=False)
    # Full thrust settles at each type's top speed: the scout's 94 N reaches its 50 m/s cap,
    # the EW aircraft is held at its 35 m/s.
    np.testing.assert_allclose(s.speed[:, 0], 50.0)
    np.testing.assert_allclose(s.speed[:, 1], 35.0)
    np.testing.assert_allclose(np.abs(s.roll[:, 0]), math.radians(40.0))
    np.testing.assert_allclose(np.abs(s.roll[:, 1]), math.radians(30.0))


def test_the_shooters_attack_zone_and_hit_odds_are_its_types():
    long_gun = {"name": "lancer", "attack_range": 600.0, "p_hit": 1.0}
    cfg = duel(long_gun, None)
    # Blue dead ahead at 500 m, flying away: inside the lancer's 600 m zone, outside 350 m.
    s = many(one_battle(cfg, [(0, 0), (0, 500.0)], [0.0, 0.0]), 32)
    act = straight(cfg, s)
    fired = np.zeros(32, dtype=bool)
    for _ in range(cfg.lock_steps):
        s, res = core.step(s, act, cfg, autoreset=False)
        fired |= res.fired[:, 0]
        assert not res.fired[:, 1].any()
    assert fired.all() and not s.alive[:, 1].any()  # p_hit 1: every shot kills
    plain = ScenarioConfig(n_red=1, n_blue=1)
    p = one_battle(plain, [(0, 0), (0, 500.0)], [0.0, 0.0])
    for _ in range(plain.lock_steps):
        p, res = core.step(p, straight(plain, p), plain, autoreset=False)
        assert not res.fired.any()


def test_the_targets_own_vulnerable_zone_decides_a_tail_shot():
    soft = {"name": "soft", "p_hit": 0.0, "p_hit_tail": 1.0, "vulnerable_range": 100.0}
    cfg = ScenarioConfig(
        n_red=1,
        n_blue=1,
        uav_types=[soft, {"name": "hard", "vulnerable_range": 100.0}],
        red_team=[{"type": "soft", "count": 1}],
        blue_team=[{"type": "hard", "count": 1}],
    )
    # Red 150 m behind blue: outside blue's 100 m tail zone, so red's normal p_hit 0 misses.
    s = many(one_battle(cfg, [(0, 0), (0, 150.0)], [0.0, 0.0]), 16)
    for _ in range(cfg.lock_steps):
        s, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
    assert res.fired[:, 0].all() and not res.hit[:, 0].any()
    # At 80 m the same shot is from the tail zone: p_hit_tail 1 always hits.
    s = many(one_battle(cfg, [(0, 0), (0, 80.0)], [0.0, 0.0]), 16)
    for _ in range(cfg.lock_steps):
        s, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
    assert res.hit[:, 0].all()


def test_spawns_keep_the_fastest_types_gap():
    cfg = mixed_5v5()
    assert cfg.top_speed == 50.0 and cfg.spawn_gap == cfg.collision_radius + 2 * 50.0 * cfg.dt
    s = core.reset(cfg, np.random.default_rng(1), 200)
    for team in (slice(0, 5), slice(5, 10)):
        pos = s.pos[:, team]
        d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1) + np.eye(5) * 1e9
        assert d.min() >= cfg.spawn_gap


# --- observations -----------------------------------------------------------------------


def test_observations_carry_each_visible_uavs_type():
    cfg = mixed_5v5(slot_order="index", comm_range=3000.0, radar_range=3000.0, attack_range=350.0)
    s = core.reset(cfg, np.random.default_rng(2), 8)
    obs = core.observations(s, cfg)
    own, ally, enemy = features(3)
    assert obs.shape[-1] == obs_dim(5, None, 3) == len(own) + 4 * len(ally) + 5 * len(enemy)
    kinds = np.eye(3)[[0, 0, 0, 1, 2] * 2]
    np.testing.assert_array_equal(obs[..., 10:13], np.broadcast_to(kinds, obs[..., :3].shape))
    # Enemy slots in index order: enemy j's type columns sit after its seven first features.
    first_enemy = len(own) + 4 * len(ally)
    red_scout_sees = obs[:, 4, first_enemy:].reshape(8, 5, len(enemy))
    seen = red_scout_sees[..., 0] > 0
    assert seen.any()
    np.testing.assert_array_equal(red_scout_sees[..., 7:10][seen], kinds[5:][np.nonzero(seen)[1]])
    np.testing.assert_array_equal(red_scout_sees[..., 7:10][~seen], 0.0)
    # An ally slot carries the ally's type: red 0's slots are red 1..4.
    red0_allies = obs[:, 0, 13 : 13 + 4 * len(ally)].reshape(8, 4, len(ally))
    linked = red0_allies[..., 0] > 0
    assert linked.all()
    np.testing.assert_array_equal(red0_allies[..., 7:10], np.broadcast_to(kinds[1:5], (8, 4, 3)))
    assert np.abs(obs).max() <= 1.0
    assert mirror_signs(5, None, 3).shape == (obs.shape[-1],)
    assert (mirror_signs(5, None, 3)[10:13] == 1.0).all()


def test_speeds_and_missiles_are_scaled_by_the_uavs_own_type():
    cfg = duel(SCOUT, EW)
    s = one_battle(cfg, [(0, 0), (0, 2000.0)], [0.0, 180.0], speed=[50.0, 35.0], missiles=[0, 1])
    obs = core.observations(s, cfg)[0]
    assert obs[0, 5] == pytest.approx(1.0) and obs[1, 5] == pytest.approx(1.0)  # at own v_max
    assert obs[0, 8] == 0.0 and obs[1, 8] == pytest.approx(1.0)  # missiles of own full load
    state = core.global_states(s, cfg)
    assert state.shape == (1, state_dim(2, 2)) and state_dim(2, 2) == 2 * 12 + 1
    np.testing.assert_array_equal(state[0, 10:12], [1.0, 0.0])  # the scout's type
    np.testing.assert_array_equal(state[0, 22:24], [0.0, 1.0])


# --- scripted rungs ---------------------------------------------------------------------


def play(cfg: ScenarioConfig, red: str, blue: str, battles: int = 64, steps: int = 100, seed=3):
    rng = np.random.default_rng(seed)
    s = core.reset(cfg, rng, battles)
    rp, bp = make_policy(red), make_policy(blue)
    fired, jam, gap = np.zeros(cfg.n_agents), np.zeros(cfg.n_agents), []
    for _ in range(steps):
        act = np.concatenate([rp(s, cfg, "red", rng), bp(s, cfg, "blue", rng)], axis=1)
        s, res = core.step(s, act, cfg, autoreset=False)
        fired += res.fired.sum(0)
        jam += s.jam_on.sum(0)
        pw = core.pairwise(s.pos, s.heading)
        both = s.alive[:, :, None] & s.alive[:, None, :] & core.tables(cfg).enemy
        gap.append(np.where(both, pw.dist, np.inf).min(axis=2))
    return fired, jam, np.min(gap, axis=0)


@pytest.mark.parametrize("rung", ["greedy", "tactical"])
def test_rungs_keep_scouts_off_the_enemy_and_never_jam_without_a_jammer(rung):
    cfg = mixed_5v5()
    fired, jam, closest = play(cfg, rung, rung)
    scouts, fighters = [4, 9], [0, 1, 2, 5, 6, 7]
    assert fired[scouts].sum() == 0 and fired[fighters].min() > 0
    assert jam[scouts].sum() == 0  # no jammer on a scout
    # A scout stands off; fighters close to their guns' range.
    scout_gap = np.median(closest[:, scouts][np.isfinite(closest[:, scouts])])
    fighter_gap = np.median(closest[:, fighters][np.isfinite(closest[:, fighters])])
    assert scout_gap > 300.0 and scout_gap > 2 * fighter_gap


def test_tactical_jams_with_each_aircrafts_own_bubble():
    # An EW aircraft out of missiles jams enemies within 1.5 times its own 700 m bubble.
    cfg = duel({**EW, "missiles": 0}, None)
    s = one_battle(cfg, [(0, 0), (0, 780.0)], [0.0, 180.0])
    act = make_policy("tactical")(s, cfg, "red", np.random.default_rng(0))
    assert act[0, 0, 2] > 0
    plain = ScenarioConfig(n_red=1, n_blue=1, missiles=0)
    s = one_battle(plain, [(0, 0), (0, 780.0)], [0.0, 180.0])
    act = make_policy("tactical")(s, plain, "red", np.random.default_rng(0))
    assert act[0, 0, 2] < 0  # 780 m is beyond 1.5 x 400 m


# --- learners, policies and checks ------------------------------------------------------


@pytest.mark.parametrize("algorithm", ["maddpg", "masac", "mappo", "ippo"])
def test_every_learner_acts_on_and_learns_from_mixed_teams(algorithm, tmp_path):
    from agents.trainer import LocalTrainer

    small = {"hidden": (16, 16)}
    if algorithm in ("maddpg", "masac"):
        small |= {"batch_size": 32, "update_every": 8, "warmup_steps": 32}
    else:
        small |= {"segment_steps": 8, "epochs": 1}
    run = RunConfig(
        scenario=mixed_5v5(max_steps=20),
        red={"kind": algorithm, "config": small},
        blue={"kind": "scripted", "name": "tactical"},
        episodes=8,
        n_battles=8,
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, tmp_path)
    learner = trainer.teams["red"].learner
    assert learner.spec.obs_dim == core.tables(run.scenario).obs_dim
    assert learner.spec.uav_types == ("fighter",) * 3 + ("ew", "scout")
    before = [p.detach().clone() for p in learner.actor.parameters()]
    result = trainer.train()
    assert result.updates["red"] > 0
    assert any(
        not np.array_equal(a.numpy(), b.detach().numpy())
        for a, b in zip(before, learner.actor.parameters(), strict=True)
    )


def test_a_policy_refuses_a_team_of_other_types():
    cfg = mixed_5v5()
    learner = make_learner(MAPPOConfig(hidden=(8,)), team_spec(cfg, "red"), seed=0)
    other = ScenarioConfig(
        uav_types=MIXED_TYPES,
        red_team=[
            {"type": "scout", "count": 1},
            {"type": "fighter", "count": 3},
            {"type": "ew", "count": 1},
        ],
        blue_team=[{"type": "fighter", "count": 5}],
    )
    s = core.reset(other, np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match=r"flies UAVs of types .*fighter.*scout"):
        LearnerPolicy(learner)(s, other, "red", np.random.default_rng(0))
    # The mix it was made for plays.
    s = core.reset(cfg, np.random.default_rng(0), 2)
    assert LearnerPolicy(learner)(s, cfg, "blue", np.random.default_rng(0)).shape == (2, 5, 3)


def test_a_league_needs_the_same_types_on_both_sides():
    run = preset("league-mappo")
    data = run.model_dump(mode="json")
    data["scenario"] |= {
        "uav_types": [t.model_dump() for t in MIXED_TYPES],
        "red_team": [{"type": "fighter", "count": 5}],
        "blue_team": [{"type": "fighter", "count": 4}, {"type": "scout", "count": 1}],
    }
    with pytest.raises(ValueError, match=r"same UAV types on both sides"):
        RunConfig(**data)


def test_the_mixed_preset_flies_the_mixed_swarm():
    run = preset("mixed-5v5")
    assert run.scenario.type_names == ("fighter", "ew", "scout")
    assert run.scenario.team_types("red") == run.scenario.team_types("blue")
    assert run.red.kind == "mappo" and run.blue.kind == "scripted"


# --- replays and frames -----------------------------------------------------------------


def test_acmi_names_each_uavs_type_and_frames_draw_unarmed_types_hollow():
    cfg = mixed_5v5(max_steps=5)
    replay = record_battle(cfg, make_policy("greedy"), make_policy("greedy"), seed=1)
    text = acmi_text(replay)
    assert text.count("ShortName=scout") == 2 and text.count("ShortName=fighter") == 6
    plain = acmi_text(
        record_battle(
            ScenarioConfig(max_steps=5), make_policy("greedy"), make_policy("greedy"), seed=1
        )
    )
    assert "ShortName" not in plain
    # The scout is drawn as an outline: its centre pixel is background, a fighter's is red.
    s = one_battle(duel(SCOUT, None), [(-500.0, 0), (500.0, 0)], [90.0, -90.0])
    frame = draw_frame(s, duel(SCOUT, None), size=257)
    red_px = draw_frame(
        one_battle(ScenarioConfig(n_red=1, n_blue=1), [(-500.0, 0), (500.0, 0)], [90.0, -90.0]),
        ScenarioConfig(n_red=1, n_blue=1),
        size=257,
    )
    x = int(round((-500.0 + 1500.0) * 256 / 3000.0))
    assert tuple(red_px[128, x]) == (220, 60, 60)
    assert tuple(frame[128, x]) != (220, 60, 60)


# --- bad input --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (
            {"uav_types": [{"name": "x", "radar_range": -1}]},
            r"radar_range must be > 0 and <= 1e\+06",
        ),
        ({"uav_types": [{"name": "x", "wingspan": 3}]}, r"wingspan\n.*Extra inputs"),
        ({"uav_types": [{"name": "x", "p_hit": 1.5}]}, r"p_hit must be between 0 and 1"),
        ({"uav_types": [{"name": "X y"}]}, r"name\n.*pattern"),
        (
            {"uav_types": [{"name": "f"}], "red_team": [{"type": "f", "count": 0}]},
            r"count must be between 1 and 64",
        ),
        ({"red_team": [{"type": "ghost", "count": 5}]}, r"red_team\[0\].type must be one of"),
        (
            {"uav_types": [{"name": "f"}], "n_red": 4, "red_team": [{"type": "f", "count": 5}]},
            r"n_red must equal the sum of red_team's counts \(5\), got 4",
        ),
        (
            {
                "uav_types": [{"name": "f"}],
                "arena_size": 800.0,
                "spawn_margin": 100.0,
                "spawn_depth": 100.0,
                "red_team": [{"type": "f", "count": 40}],
            },
            r"n_red must be at most \d+ for this arena",
        ),
        (
            {"uav_types": [{"name": "f", "attack_range": 900.0}]},
            r"uav_types\[0\] \(f\): attack_range must be at most radar_range",
        ),
        (
            {"uav_types": [{"name": "f", "v_init": 45.0}]},
            r"uav_types\[0\] \(f\): v_init must be between v_min \(15.0\) and v_max \(40.0\)",
        ),
        ({"uav_types": [{"name": "default"}]}, r"must not be 'default'"),
        ({"uav_types": [{"name": "f"}, {"name": "f"}]}, r"already the name of a type"),
        (
            {"uav_types": [{"name": "f"}], "red_team": [{"type": "f", "count": 2}], "obs_k": 6},
            r"obs_k must be at most the larger team \(5\)",
        ),
    ],
)
def test_a_bad_type_list_is_refused_before_any_battle(fields, message):
    with pytest.raises(ValueError, match=message):
        ScenarioConfig(**fields)


def test_a_frozen_team_of_other_types_is_refused(tmp_path):
    from agents.trainer import LocalTrainer

    def run(scenario, red):
        return RunConfig(
            scenario=scenario,
            red=red,
            blue={"kind": "scripted", "name": "greedy"},
            episodes=4,
            n_battles=4,
            checkpoint_every=0,
        )

    mappo = {"kind": "mappo", "config": {"hidden": (8,), "segment_steps": 4, "epochs": 1}}
    LocalTrainer(run(mixed_5v5(max_steps=10), mappo), tmp_path / "src").train()
    ckpt = str(next((tmp_path / "src" / "checkpoints").glob("ckpt-*.pt")))
    # The same sizes and observations, the scout first instead of last.
    swapped = ScenarioConfig(
        uav_types=MIXED_TYPES,
        max_steps=10,
        red_team=[
            {"type": "scout", "count": 1},
            {"type": "fighter", "count": 3},
            {"type": "ew", "count": 1},
        ],
        blue_team=[
            {"type": "fighter", "count": 3},
            {"type": "ew", "count": 1},
            {"type": "scout", "count": 1},
        ],
    )
    assert core.tables(swapped).obs_dim == core.tables(mixed_5v5()).obs_dim
    with pytest.raises(ValueError, match=r"uav_types=.*its UAVs would be other aircraft"):
        LocalTrainer(run(swapped, {"kind": "frozen", "checkpoint": ckpt}))
    trainer = LocalTrainer(run(mixed_5v5(max_steps=10), {"kind": "frozen", "checkpoint": ckpt}))
    assert trainer.teams["red"].actor is not None
