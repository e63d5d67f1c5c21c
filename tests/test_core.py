"""The batched core: determinism, batch independence, in-place resets, outcomes, rewards."""

import hashlib

import numpy as np
import pytest
from pydantic import ValidationError

from envs import core
from envs.config import RewardConfig, ScenarioConfig
from envs.state import BattleState
from tests.helpers import one_battle, straight

pytestmark = pytest.mark.in_process

CFG = ScenarioConfig()


def run_hashes(cfg: ScenarioConfig, seed: int, b: int, steps: int) -> list[str]:
    rng = np.random.default_rng(seed)
    s = core.reset(cfg, rng, b)
    out = []
    for _ in range(steps):
        a = rng.uniform(-1, 1, (b, cfg.n_agents, 3))
        s, res = core.step(s, a, cfg)
        h = hashlib.sha256()
        for arr in (s.pos, s.heading, s.alive, s.lock, res.obs, res.reward, res.done):
            h.update(np.ascontiguousarray(arr).tobytes())
        out.append(h.hexdigest())
    return out


def test_same_seed_same_trajectory_to_the_end_of_the_episode():
    a = run_hashes(CFG, 11, 4, CFG.max_steps + 5)  # crosses one in-place reset
    assert a == run_hashes(CFG, 11, 4, CFG.max_steps + 5)
    assert a != run_hashes(CFG, 12, 4, CFG.max_steps + 5)


def greedy_actions(state: BattleState, cfg: ScenarioConfig) -> np.ndarray:
    """Deterministic per-battle actions: each UAV turns toward the nearest live enemy."""
    tb = core.tables(cfg)
    d = np.linalg.norm(state.pos[:, None] - state.pos[:, :, None], axis=-1)
    d = np.where(tb.enemy[None] & state.alive[:, None, :], d, np.inf)
    j = np.argmin(d, axis=-1)
    target = np.take_along_axis(state.pos, j[..., None].repeat(2, -1), axis=1)
    rel = target - state.pos
    want = np.arctan2(rel[..., 0], rel[..., 1])
    err = np.angle(np.exp(1j * (want - state.heading)))
    a = np.zeros((*state.alive.shape, 3))
    a[..., 0] = np.clip(3 * err - 2 * state.roll, -1, 1)
    a[..., 1] = 1.0
    a[..., 2] = np.where(np.abs(err) > 2.0, 1.0, -1.0)
    return a


def test_each_battle_of_a_batch_equals_the_same_battle_alone():
    rng = np.random.default_rng(5)
    batch = core.reset(CFG, rng, 6)
    solo = [batch.take(np.array([b])) for b in range(6)]
    for _ in range(CFG.max_steps + 20):  # through an in-place reset
        batch, res = core.step(batch, greedy_actions(batch, CFG), CFG)
        for b in range(6):
            solo[b], r1 = core.step(solo[b], greedy_actions(solo[b], CFG), CFG)
            np.testing.assert_array_equal(r1.obs[0], res.obs[b])
            np.testing.assert_array_equal(r1.reward[0], res.reward[b])
            np.testing.assert_array_equal(solo[b].pos[0], batch.pos[b])


def test_a_battle_that_ends_resets_in_place_without_disturbing_the_others():
    cfg = ScenarioConfig(n_red=1, n_blue=1)
    half = cfg.arena_size / 2
    edge = one_battle(cfg, [(half - 1.0, 0), (0, 0)], [90.0, 0.0])  # red leaves at once
    others = core.reset(cfg, np.random.default_rng(0), 3)
    batch = BattleState.concat([edge, others])
    alone = others
    batch, res = core.step(batch, straight(cfg, batch), cfg)
    alone, res_alone = core.step(alone, straight(cfg, alone), cfg)
    assert res.done.tolist() == [True, False, False, False]
    assert batch.t[0] == 0 and batch.episode[0] == 1 and batch.alive[0].all()
    assert res.final_obs[0, 0].sum() == 0  # red was destroyed: its last observation is blank
    assert not np.array_equal(res.obs[0], res.final_obs[0])
    np.testing.assert_array_equal(res.obs[1:], res_alone.obs)
    np.testing.assert_array_equal(res.final_obs[1:], res.obs[1:])
    for field in ("pos", "heading", "lock", "key"):
        np.testing.assert_array_equal(getattr(batch, field)[1:], getattr(alone, field))


def test_time_limit_survivor_rule_and_draw_rule():
    cfg = ScenarioConfig(n_red=2, n_blue=1, max_steps=3)
    far = [(-1000, -600), (-1000, 600), (1000, 0)]
    s = one_battle(cfg, far, [0.0, 0.0, 0.0])
    for _ in range(3):
        s, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
    assert res.done[0] and res.outcome[0].tolist() == [1, -1]
    assert res.truncated[0].all() and not res.terminated[0].any()
    np.testing.assert_allclose(res.terms["outcome"][0], [20.0, 20.0, -20.0])
    draw_cfg = cfg.model_copy(update={"timeout_rule": "draw"})
    s = one_battle(draw_cfg, far, [0.0, 0.0, 0.0])
    for _ in range(3):
        s, res = core.step(s, straight(draw_cfg, s), draw_cfg, autoreset=False)
    assert res.outcome[0].tolist() == [0, 0]


def test_mutual_destruction_is_a_draw():
    cfg = ScenarioConfig(n_red=1, n_blue=1)
    s = one_battle(cfg, [(0, 0), (4, 0)], [0.0, 0.0])
    _, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
    assert res.done[0] and res.outcome[0].tolist() == [0, 0]
    assert res.terminated[0].all()


def test_crashing_out_of_a_lost_battle_is_no_better_than_fighting_it_to_the_loss():
    # Issue 19 bug 4: 2 vs 3 over 3 steps, shaping off.  Red 0 flies out of the arena on
    # step 1; red 1 flies on and loses at the time limit, 1 survivor against 3.
    cfg = ScenarioConfig(
        n_red=2, n_blue=3, max_steps=3, rewards=RewardConfig(advantage=0.0, closing=0.0)
    )
    half = cfg.arena_size / 2
    s = one_battle(
        cfg,
        [(-half + 1.0, 0), (-1000, 500), (1000, -500), (1000, 0), (1000, 500)],
        [-90.0, 90.0, -90.0, -90.0, -90.0],
    )
    returns = np.zeros(cfg.n_agents)
    for _ in range(cfg.max_steps):
        s, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
        returns += res.reward[0]
    assert res.done[0] and res.outcome[0].tolist() == [-1, 1]
    w = cfg.rewards
    assert returns[0] == pytest.approx(-w.death - w.loss)  # -30: the crash and the loss
    assert returns[1] == pytest.approx(-w.loss)  # -20: fought to the end
    np.testing.assert_allclose(returns[2:], w.win)
    # The crash costs the loss even when the battle is not lost: blue starts with one UAV,
    # red 1 holds a 1 vs 1 draw at the limit and gets the draw, red 0 still the loss.
    s = one_battle(
        cfg,
        [(-half + 1.0, 0), (-1000, 500), (1000, -500), (1000, 0), (1000, 500)],
        [-90.0, 90.0, -90.0, -90.0, -90.0],
        alive=[True, True, False, False, True],
    )
    returns = np.zeros(cfg.n_agents)
    for _ in range(cfg.max_steps):
        s, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
        returns += res.reward[0]
    assert res.done[0] and res.outcome[0].tolist() == [0, 0]
    assert returns[0] == pytest.approx(-w.death - w.loss)
    assert returns[1] == pytest.approx(w.draw)


def test_reward_is_the_sum_of_its_terms_and_down_uavs_get_nothing():
    rng = np.random.default_rng(2)
    s = core.reset(CFG, rng, 32)
    for _ in range(60):
        s, res = core.step(s, greedy_actions(s, CFG), CFG)
        np.testing.assert_allclose(res.reward, sum(res.terms.values()), rtol=1e-5, atol=1e-5)
        assert np.all(res.reward[~res.active] == 0)


def test_boundary_term_grows_across_the_edge_zone_and_is_off_by_default():
    # Arena half-size 1500 m, margin 400 m: red flies north along x = 0 toward the edge.
    cfg = ScenarioConfig(n_red=1, n_blue=1, rewards=RewardConfig(boundary=0.5, boundary_margin=400))
    s = one_battle(cfg, [(0, 1200), (-500, -500)], [0.0, 180.0])
    penalties = []
    for _ in range(3):
        s, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
        depth = 1500 - s.pos[0, 0, 1]
        np.testing.assert_allclose(res.terms["boundary"][0, 0], -0.5 * (1 - depth / 400))
        assert res.terms["boundary"][0, 1] == 0.0  # 1000 m from every edge
        penalties.append(res.terms["boundary"][0, 0])
    assert penalties[0] > penalties[1] > penalties[2]  # closer to the edge, larger penalty
    _, plain = core.step(s, straight(cfg, s), ScenarioConfig(n_red=1, n_blue=1), autoreset=False)
    assert "boundary" not in plain.terms


def test_zero_sum_option_makes_team_totals_cancel():
    cfg = ScenarioConfig(rewards=RewardConfig(zero_sum=True))
    red = core.tables(cfg).red
    rng = np.random.default_rng(4)
    s = core.reset(cfg, rng, 32)
    for _ in range(60):
        s, res = core.step(s, greedy_actions(s, cfg), cfg)
        r = res.reward.astype(np.float64)
        np.testing.assert_allclose(r[:, red].sum(1), -r[:, ~red].sum(1), atol=1e-3)
        assert "zero_sum" in res.terms


def test_observations_shape_range_and_padding_for_uneven_teams():
    cfg = ScenarioConfig(n_red=3, n_blue=7)
    tb = core.tables(cfg)
    assert tb.obs_dim == 10 + 6 * 7 + 7 * 9
    s = core.reset(cfg, np.random.default_rng(0), 16)
    for _ in range(30):
        s, res = core.step(s, greedy_actions(s, cfg), cfg)
        assert res.obs.shape == (16, 10, tb.obs_dim) and res.obs.dtype == np.float32
        assert np.all(np.abs(res.obs) <= 1.0)
        # Red has only 2 allies: ally slots 3..6 are padding and always zero.
        ally = res.obs[:, :3, 10 : 10 + 6 * 7].reshape(16, 3, 6, 7)
        assert not ally[:, :, 2:].any()
        # Blue faces only 3 red UAVs: enemy slots 4..7 are padding.
        enemy = res.obs[:, 3:, 10 + 6 * 7 :].reshape(16, 7, 7, 9)
        assert not enemy[:, :, 3:].any()
        assert not res.obs[~s.alive].any()


def test_global_state_holds_each_uavs_true_state_and_the_time_left():
    cfg = ScenarioConfig(n_red=1, n_blue=2)
    s = one_battle(
        cfg,
        [(750.0, -300.0), (-1500.0, 0.0), (0.0, 0.0)],
        [90.0, 0.0, 210.0],
        speed=[40.0, 15.0, 27.5],
        roll=np.radians([15.0, 0.0, -30.0]),
        missiles=[1, 2, 0],
        jam_on=[False, True, False],
        alive=[True, True, False],
    )
    s = BattleState(**{**s.__dict__, "t": np.array([25], dtype=np.int32)})
    g = core.global_states(s, cfg)
    assert g.shape == (1, core.tables(cfg).state_dim) == (1, 31)
    # alive, x/1500, y/1500, sin, cos heading, roll/30deg, speed 15..40 to -1..1, jam on,
    # jammed, missiles/2; a down UAV is all zeros; last, the time left 1 - 25/100.
    want = [
        [1, 0.5, -0.2, 1, 0, 0.5, 1, 0, 0, 0.5],
        [1, -1, 0, 0, 1, 0, -1, 1, 0, 1],
        [0] * 10,
    ]
    np.testing.assert_allclose(g[0, :-1].reshape(3, 10), want, atol=1e-6)
    assert g[0, -1] == pytest.approx(0.75)


def test_bad_actions_are_refused_with_the_agent_named():
    s = core.reset(CFG, np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match=r"shape \(2, 10, 3\)"):
        core.step(s, np.zeros((2, 10, 2)), CFG)
    a = np.zeros((2, 10, 3))
    a[1, 6, 0] = np.nan
    with pytest.raises(ValueError, match="blue_1 in battle 1"):
        core.step(s, a, CFG)


def test_out_of_range_actions_are_clipped_and_dead_agents_may_send_nan():
    s = core.reset(CFG, np.random.default_rng(0), 1)
    big = np.full((1, 10, 3), 7.0)
    s1, r1 = core.step(s, big, CFG)
    s2, r2 = core.step(s, np.ones((1, 10, 3)), CFG)
    np.testing.assert_array_equal(r1.obs, r2.obs)
    dead = core.build_state(CFG, s.pos, s.heading, alive=np.arange(10)[None] != 0)
    a = np.zeros((1, 10, 3))
    a[0, 0] = np.nan
    core.step(dead, a, CFG)


def test_spawn_keeps_teammates_a_first_step_apart_up_to_64_a_side():
    # Before the fix the jitter let 64 a side start 8.4 m apart, inside the 10 m collision
    # radius, and battles collided on their first step.
    cfg = ScenarioConfig(n_red=64, n_blue=64)
    assert cfg.spawn_gap == 50.0 and cfg.spawn_layers(64) == 2 and cfg.spawn_layers(5) == 1
    rng = np.random.default_rng(3)
    s = core.reset(cfg, rng, 100)
    tb = core.tables(cfg)
    d = np.linalg.norm(s.pos[:, :, None] - s.pos[:, None, :], axis=-1) + tb.far_diagonal
    assert d[:, tb.ally].min() >= cfg.spawn_gap
    assert d[:, tb.enemy].min() > 500.0
    half = cfg.arena_size / 2 - cfg.spawn_margin
    assert np.abs(s.pos[..., 1]).max() <= half and np.abs(s.pos[..., 0]).max() <= half
    # Whatever they do first, nobody collides on step 1 (full thrust, hard random turns).
    a = rng.uniform(-1, 1, (100, cfg.n_agents, 3))
    a[..., 1] = 1.0
    a[..., 0] = np.sign(a[..., 0])
    _, res = core.step(s, a, cfg, autoreset=False)
    assert not res.died.any()


def test_a_team_the_spawn_strip_cannot_place_is_refused_with_the_field_named():
    small = {"arena_size": 1200.0, "spawn_margin": 100.0, "spawn_depth": 100.0}
    # 1000 m by 100 m: 20 bands of 50 m in each of 2 rows.
    with pytest.raises(ValidationError, match=r"n_blue must be at most 40 for this arena.*got 41"):
        ScenarioConfig(n_red=5, n_blue=41, **small)
    s = core.reset(ScenarioConfig(n_red=40, n_blue=40, **small), np.random.default_rng(0), 50)
    d = np.linalg.norm(s.pos[:, :40, None] - s.pos[:, None, :40], axis=-1) + np.eye(40) * 1e9
    assert d.min() >= 50.0


def test_spawn_strips_that_leave_the_teams_no_gap_are_refused():
    # 3000 m arena, 50 m spawn gap (10 m + 2 x 40 m/s x 0.5 s): the strips may reach 1475 m in.
    ScenarioConfig(spawn_margin=1000.0, spawn_depth=475.0)
    with pytest.raises(ValidationError, match=r"at most \(arena_size - spawn_gap\) / 2 \(1475 m"):
        ScenarioConfig(spawn_margin=1000.0, spawn_depth=500.0)  # both strips end at x = 0
    s = core.reset(
        ScenarioConfig(spawn_margin=1000.0, spawn_depth=475.0), np.random.default_rng(1), 200
    )
    tb = core.tables(ScenarioConfig())
    d = np.linalg.norm(s.pos[:, :, None] - s.pos[:, None, :], axis=-1)
    assert d[:, tb.enemy].min() >= 50.0


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("n_red", 0, "n_red must be between 1 and 64, got 0"),
        ("n_blue", 65, "n_blue must be between 1 and 64, got 65"),
        ("radar_range", -5.0, "radar_range must be > 0"),
        ("attack_half_angle", 190.0, "attack_half_angle must be > 0 and <= 180"),
        ("p_hit", 1.5, "p_hit must be between 0 and 1"),
    ],
)
def test_config_out_of_range_names_the_field_and_range(field, value, message):
    with pytest.raises(ValidationError, match=message):
        ScenarioConfig(**{field: value})


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("n_red", True, "n_red must be a number, got True"),
        ("n_red", "5", "n_red must be a number, got '5'"),
        ("p_hit", False, "p_hit must be a number, got False"),
        ("zero_sum", 1, "zero_sum must be true or false, got 1"),
        ("zero_sum", "yes", "zero_sum must be true or false, got 'yes'"),
    ],
)
def test_config_refuses_values_json_schema_calls_another_type(field, value, message):
    # pydantic's lax mode would take these; the OpenAPI clients read says they are invalid
    model = RewardConfig if field == "zero_sum" else ScenarioConfig
    with pytest.raises(ValidationError, match=message):
        model(**{field: value})
    assert ScenarioConfig(p_hit=1).p_hit == 1.0  # an integer is a number


def test_config_is_frozen_and_refuses_unknown_fields():
    with pytest.raises(ValidationError, match="Extra inputs"):
        ScenarioConfig(n_reds=3)
    with pytest.raises(ValidationError):
        CFG.n_red = 3  # type: ignore[misc]
    with pytest.raises(ValidationError, match="attack_range must be at most radar_range"):
        ScenarioConfig(attack_range=900.0)


def test_enemy_bearing_in_the_observation_is_off_the_nose_positive_right():
    cfg = ScenarioConfig(n_red=1, n_blue=1)
    s = one_battle(cfg, [(0, 0), (300, 300)], [0.0, 0.0])  # blue ahead and to the right
    obs = core.observations(s, cfg)[0, 0]
    enemy = obs[10 : 10 + 9]
    assert enemy[0] == 1.0
    assert enemy[1] == pytest.approx(np.sqrt(0.5), abs=1e-6)
    assert enemy[2] == pytest.approx(np.sqrt(0.5), abs=1e-6)
    assert enemy[6] == pytest.approx(np.hypot(300, 300) / cfg.radar_range, abs=1e-6)
    left = core.observations(one_battle(cfg, [(0, 0), (-300, 300)], [0.0, 0.0]), cfg)[0, 0]
    assert left[10 + 2] == pytest.approx(-np.sqrt(0.5), abs=1e-6)


@pytest.mark.parametrize("obs_k", [None, 2])
def test_mirror_signs_turn_an_observation_into_that_of_the_mirrored_battle(obs_k):
    from envs.observations import mirror_signs

    cfg = ScenarioConfig(n_red=3, n_blue=4, obs_k=obs_k)
    rng = np.random.default_rng(8)
    pos = rng.uniform(-600, 600, (1, 7, 2))
    heading = rng.uniform(-np.pi, np.pi, (1, 7))
    roll = rng.uniform(-0.4, 0.4, (1, 7))
    s = core.build_state(cfg, pos, heading, roll=roll)
    mirrored = core.build_state(cfg, pos * [-1.0, 1.0], -heading, roll=-roll)
    signs = mirror_signs(cfg.max_team, cfg.obs_k)
    np.testing.assert_allclose(
        core.observations(mirrored, cfg), core.observations(s, cfg) * signs, atol=1e-6
    )


def _slot_blocks(obs: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, A, K-1, 7) ally and (B, A, K, 9) enemy slot blocks of observations."""
    b, a = obs.shape[:2]
    ally = obs[..., 10 : 10 + (k - 1) * 7].reshape(b, a, k - 1, 7)
    return ally, obs[..., 10 + (k - 1) * 7 :].reshape(b, a, k, 9)


def test_nearest_slot_order_sorts_each_uavs_slots_by_range_and_keeps_their_contents():
    index = ScenarioConfig(n_red=3, n_blue=5)
    nearest = index.model_copy(update={"slot_order": "nearest"})
    s = core.reset(index, np.random.default_rng(4), 16)
    contacts = 0.0
    for t in range(60):
        s, _ = core.step(s, greedy_actions(s, index), index)
        if t % 10:
            continue
        by_index, by_range = core.observations(s, index), core.observations(s, nearest)
        np.testing.assert_array_equal(by_range[..., :10], by_index[..., :10])  # own block
        for blk_i, blk_r in zip(_slot_blocks(by_index, 5), _slot_blocks(by_range, 5), strict=True):
            filled = blk_r[..., 0] > 0
            # Filled slots first, then empty (all-zero) ones ...
            assert not (np.diff(filled.astype(int), axis=2) > 0).any()
            assert not blk_r[~filled].any()
            # ... filled ones nearest first ...
            rng = np.where(filled, blk_r[..., 3], np.inf)
            assert (np.diff(rng, axis=2)[filled[..., 1:]] >= 0).all()
            # ... and the same slots as in index order, only moved.
            np.testing.assert_array_equal(np.sort(blk_r, axis=2), np.sort(blk_i, axis=2))
        contacts += _slot_blocks(by_range, 5)[1][..., 0].sum()
    assert contacts > 100  # the battles had contacts to sort


def test_obs_k_keeps_the_nearest_k_allies_and_enemies_of_each_uav():
    # 20 vs 20, 8 slots each side: the observation does not grow with the teams.
    full = ScenarioConfig(n_red=20, n_blue=20, slot_order="nearest")
    k8 = full.model_copy(update={"obs_k": 8})
    assert core.tables(k8).obs_dim == 10 + 8 * 7 + 8 * 9 == 138
    assert core.tables(ScenarioConfig(n_red=64, n_blue=64, obs_k=8)).obs_dim == 138
    s = core.reset(full, np.random.default_rng(2), 8)
    contacts = 0.0
    for t in range(50):
        s, res = core.step(s, greedy_actions(s, full), full, autoreset=False)
        if t % 10 == 9:
            whole, near = core.observations(s, full), core.observations(s, k8)
            ally, enemy = _slot_blocks(whole, 20)
            np.testing.assert_array_equal(near[..., :10], whole[..., :10])
            np.testing.assert_array_equal(
                near[..., 10 : 10 + 56], ally[:, :, :8].reshape(8, 40, -1)
            )
            np.testing.assert_array_equal(near[..., 10 + 56 :], enemy[:, :, :8].reshape(8, 40, -1))
            contacts += enemy[..., 0].sum()
    assert contacts > 100
    # The nearest k whatever the slot order (index order is sorted first, then cut).
    by_index = ScenarioConfig(n_red=20, n_blue=20, obs_k=8)
    np.testing.assert_array_equal(core.observations(s, by_index), core.observations(s, k8))
    # 2 against 3 with k = 3: 2 ally slots (K - 1, padding for red) and 3 enemy slots.
    small = ScenarioConfig(n_red=2, n_blue=3, obs_k=3)
    assert core.tables(small).obs_dim == 10 + 2 * 7 + 3 * 9


def test_obs_k_beyond_the_larger_team_is_refused_with_the_field_named():
    with pytest.raises(
        ValidationError, match=r"obs_k must be at most the larger team \(5\), got 6"
    ):
        ScenarioConfig(obs_k=6)
    with pytest.raises(ValidationError, match=r"obs_k must be between 1 and 64, got 0"):
        ScenarioConfig(obs_k=0)


def test_nearest_slot_order_puts_the_nearest_enemy_first_even_at_a_higher_index():
    cfg = ScenarioConfig(n_red=1, n_blue=3, slot_order="nearest")
    s = one_battle(cfg, [(0, 0), (0, 700), (0, 200), (0, 450)], [0.0, 0.0, 0.0, 0.0])
    enemy = _slot_blocks(core.observations(s, cfg), 3)[1][0, 0]
    diag = 2 * np.sqrt(2) * cfg.arena_size / 2
    np.testing.assert_allclose(enemy[:, 3], np.array([200, 450, 700]) / diag, rtol=1e-5)
    # Sorting is idempotent: already ordered slots stay as they are.
    from envs.observations import sort_slots

    block = enemy[None, None].copy()
    sort_slots(block)
    np.testing.assert_array_equal(block[0, 0], enemy)
