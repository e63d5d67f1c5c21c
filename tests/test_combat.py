"""Locking, firing, hit probabilities, collisions and the arena boundary."""

import numpy as np
import pytest

from envs import core
from envs.config import ScenarioConfig
from envs.state import BOUNDARY, COLLISION, MISSILE, BattleState
from tests.helpers import many, one_battle, straight

pytestmark = pytest.mark.in_process

CFG = ScenarioConfig(n_red=1, n_blue=1)


def tail_chase(cfg: ScenarioConfig = CFG, gap: float = 150.0) -> BattleState:
    """Red 0 directly behind blue 0, both flying north at the same speed."""
    return one_battle(
        cfg,
        [(0, -gap), (0, 0)] + [(1000.0 * k, 1200.0) for k in range(cfg.n_agents - 2)],
        [0.0] * cfg.n_agents,
    )


def test_target_held_for_lock_steps_is_fired_on_then():
    s = tail_chase()
    a = straight(CFG, s)
    fired_at = []
    for step in range(1, CFG.lock_steps + 2):
        s, res = core.step(s, a, CFG, autoreset=False)
        if res.fired[0, 0]:
            fired_at.append(step)
            assert res.target[0, 0] == 1
            break
    assert fired_at == [CFG.lock_steps]
    assert s.missiles[0, 0] == CFG.missiles - 1


def test_losing_the_target_resets_the_lock():
    s = tail_chase()
    s, _ = core.step(s, straight(CFG, s), CFG, autoreset=False)
    s, _ = core.step(s, straight(CFG, s), CFG, autoreset=False)
    assert s.lock[0, 0, 1] == 2 == CFG.lock_steps - 1  # one step short of a shot
    # Blue slides 150 m out to red's right wing (bearing 90 deg, far outside the 30 deg cone),
    # still in radar range; the lock red built is carried over.
    beside = s.pos.copy()
    beside[0, 1] = s.pos[0, 0] + [150.0, 0.0]
    out = BattleState(**{**core.build_state(CFG, beside, s.heading).__dict__, "lock": s.lock})
    out, res = core.step(out, straight(CFG, out), CFG, autoreset=False)
    assert out.lock[0, 0, 1] == 0 and not res.fired[0, 0]
    # Back in the cone: the count starts again from 1, so no shot for lock_steps - 1 steps.
    back = BattleState(**{**tail_chase().__dict__, "lock": out.lock})
    for k in range(1, CFG.lock_steps):
        back, res = core.step(back, straight(CFG, back), CFG, autoreset=False)
        assert back.lock[0, 0, 1] == k and not res.fired[0, 0]
    back, res = core.step(back, straight(CFG, back), CFG, autoreset=False)
    assert res.fired[0, 0]


def test_no_lock_while_jamming_and_no_shot_without_missiles():
    s = tail_chase()
    a = straight(CFG, s)
    a[0, 0, 2] = 1.0
    for _ in range(CFG.lock_steps + 2):
        s, res = core.step(s, a, CFG, autoreset=False)
        assert not res.fired[0, 0]
    empty = tail_chase()
    empty = BattleState(**{**empty.__dict__, "missiles": np.array([[0, 2]], dtype=np.int32)})
    for _ in range(CFG.lock_steps + 2):
        empty, res = core.step(empty, straight(CFG, empty), CFG, autoreset=False)
        assert not res.fired[0, 0]


def first_shot_hit_rate(state: BattleState, cfg: ScenarioConfig, jam_blue: bool = False) -> float:
    s = many(state, 4000)
    a = straight(cfg, s)
    if jam_blue:
        a[:, -1, 2] = 1.0
    for _ in range(cfg.lock_steps):
        s, res = core.step(s, a, cfg, autoreset=False)
    assert res.fired[:, 0].all()
    return float(res.hit[:, 0].mean())


def test_tail_shot_hits_more_often_than_a_frontal_one():
    p_tail = first_shot_hit_rate(tail_chase(), CFG)
    # Head-on at 300 m: in each other's nose cone, far from any tail; a head-on pass
    # closes fast, so this one locks in a single step.
    head_on = one_battle(CFG, [(0, -150), (0, 150)], [0.0, 180.0])
    p_front = first_shot_hit_rate(head_on, CFG.model_copy(update={"lock_steps": 1}))
    assert p_tail == pytest.approx(CFG.p_hit_tail, abs=0.03)
    assert p_front == pytest.approx(CFG.p_hit, abs=0.03)


def test_jammed_shooter_hits_less_often():
    cfg = ScenarioConfig(n_red=1, n_blue=2)
    # Blue 1 jams from 300 m off red's wing, outside red's nose cone.
    s = one_battle(cfg, [(0, -150), (0, 0), (-300, -150)], [0.0, 0.0, 0.0])
    p = first_shot_hit_rate(s, cfg, jam_blue=True)
    assert p == pytest.approx(cfg.p_hit_tail * cfg.jam_hit_factor, abs=0.03)


def test_a_hit_kills_and_credits_the_shooter():
    s = many(tail_chase(), 200)
    a = straight(CFG, s)
    for _ in range(CFG.lock_steps):
        s, res = core.step(s, a, CFG, autoreset=False)
    hit = res.hit[:, 0]
    assert hit.any() and (~hit).any()
    np.testing.assert_array_equal(s.alive[:, 1], ~hit)
    np.testing.assert_array_equal(s.death_cause[hit, 1], MISSILE)
    np.testing.assert_array_equal(res.kills[:, 0], hit)
    np.testing.assert_allclose(res.terms["kill"][:, 0], CFG.rewards.kill * hit)
    np.testing.assert_allclose(res.terms["death"][:, 1], -CFG.rewards.death * hit)
    assert res.done[hit].all() and (res.outcome[hit] == [1, -1]).all()


def test_collision_destroys_both_uavs_of_either_team():
    cfg = ScenarioConfig(n_red=2, n_blue=1)
    s = one_battle(cfg, [(0, 0), (0, 5), (1200, 0)], [90, 90, -90])
    s1, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
    assert s1.alive[0].tolist() == [False, False, True]
    assert (s1.death_cause[0, :2] == COLLISION).all()
    assert res.done[0] and res.outcome[0].tolist() == [-1, 1]


def test_leaving_the_arena_destroys_the_uav():
    half = CFG.arena_size / 2
    s = one_battle(CFG, [(half - 1.0, 0), (0, 0)], [90.0, 0.0])
    s1, res = core.step(s, straight(CFG, s), CFG, autoreset=False)
    assert not s1.alive[0, 0] and s1.death_cause[0, 0] == BOUNDARY
    assert res.terminated[0].all() and res.outcome[0].tolist() == [-1, 1]


def test_uavs_cannot_pass_through_each_other_between_steps():
    # Head-on at 40 m/s each, 20 m apart: after one step they have crossed (40 m closed),
    # 20 m apart at both end points, yet they met in between.
    cfg = ScenarioConfig(n_red=1, n_blue=1)
    s = one_battle(cfg, [(0, -10), (0, 10)], [0.0, 180.0], speed=[40.0, 40.0])
    s1, res = core.step(s, straight(cfg, s, thrust=1.0), cfg, autoreset=False)
    assert abs(s1.pos[0, 0, 1] - s1.pos[0, 1, 1]) > cfg.collision_radius
    assert not s1.alive[0].any() and (s1.death_cause[0] == COLLISION).all()
    # Side by side on parallel tracks 30 m apart: no collision.
    s = one_battle(cfg, [(0, 0), (30, 0)], [0.0, 0.0])
    s1, _ = core.step(s, straight(cfg, s), cfg, autoreset=False)
    assert s1.alive[0].all()


def test_a_jammed_shot_beyond_missile_reach_always_misses():
    cfg = ScenarioConfig(n_red=1, n_blue=2, jam_range_error=0.9)
    # Red tail-chases blue 0 at 500 m (beyond d_ac = 350 m); blue 1 jams red from its wing.
    base = one_battle(cfg, [(0, -500), (0, 0), (-300, -500)], [0.0, 0.0, 0.0])
    s = many(base, 3000)
    a = straight(cfg, s)
    a[:, 2, 2] = 1.0
    fired = hits = 0
    for _ in range(12):
        s, res = core.step(s, a, cfg, autoreset=False)
        fired += int(res.fired[:, 0].sum())
        hits += int(res.hit[:, 0].sum())
    assert fired > 0  # the corrupted range did put the target "inside" the zone
    assert hits == 0


def test_lock_term_pays_its_weight_per_shot_over_the_lock_steps_and_nothing_when_jamming():
    from envs.config import RewardConfig

    cfg = CFG.model_copy(update={"rewards": RewardConfig(lock=3.0, advantage=0.0, closing=0.0)})
    s = tail_chase(cfg)
    paid = []
    for _ in range(cfg.lock_steps):
        s, res = core.step(s, straight(cfg, s), cfg, autoreset=False)
        paid.append(res.terms["lock"][0].tolist())
    assert res.fired[0, 0]  # the lock matured and red fired on the last of those steps
    np.testing.assert_allclose(paid, [[3.0 / cfg.lock_steps, 0.0]] * cfg.lock_steps)
    # A jamming UAV's lock does not grow: no pay.
    s = tail_chase(cfg)
    jam = straight(cfg, s)
    jam[0, 0, 2] = 1.0
    _, res = core.step(s, jam, cfg, autoreset=False)
    assert res.terms["lock"][0, 0] == 0.0
    # Nor does an unarmed UAV's (its lock can lead to no shot).
    unarmed = one_battle(cfg, [(0, -150), (0, 0)], [0.0, 0.0], missiles=[0, 2])
    after, res = core.step(unarmed, straight(cfg, unarmed), cfg, autoreset=False)
    assert after.lock[0, 0, 1] == 1 and res.terms["lock"][0, 0] == 0.0
    # Off by default: no term at all.
    _, plain = core.step(tail_chase(), straight(CFG, tail_chase()), CFG, autoreset=False)
    assert "lock" not in plain.terms


def test_shot_term_prices_each_shot_at_its_hit_probability_less_the_par():
    from envs.config import RewardConfig

    w, par = 10.0, 0.3
    rewards = RewardConfig(shot=w, shot_par=par, advantage=0.0, closing=0.0)
    cfg = CFG.model_copy(update={"rewards": rewards})

    def shot_pay(s: BattleState, a: np.ndarray, c: ScenarioConfig = cfg) -> list[list[float]]:
        paid = []
        for _ in range(c.lock_steps):
            s, res = core.step(s, a, c, autoreset=False)
            paid.append(res.terms["shot"][0].tolist())
        assert res.fired[0, 0]
        return paid

    quiet = [[0.0, 0.0]] * (cfg.lock_steps - 1)
    # From the target's tail (150 m, dead astern): p_hit_tail, paid on the step it fires.
    s = tail_chase(cfg)
    np.testing.assert_allclose(shot_pay(s, straight(cfg, s)), quiet + [[w * (0.85 - par), 0.0]])
    # The target jams the shooter (150 m is well inside its bubble and a +-50% reading of it
    # inside the attack zone): a third of the odds, below the par, a cost.
    a = straight(cfg, s)
    a[0, 1, 2] = 1.0
    np.testing.assert_allclose(shot_pay(s, a), quiet + [[w * (0.85 * 0.3 - par), 0.0]])
    # Head-on at 150 m: each in the other's nose, neither on a tail; both fire at p_hit.
    head_on = one_battle(cfg, [(0, -150), (0, 0)], [0.0, 180.0])
    both = w * (0.4 - par)
    np.testing.assert_allclose(shot_pay(head_on, straight(cfg, head_on)), quiet + [[both, both]])
    # Per team: blue's zero weight pays blue nothing for the same shot.
    red_only = cfg.model_copy(update={"blue_rewards": RewardConfig(advantage=0.0, closing=0.0)})
    paid = shot_pay(head_on, straight(red_only, head_on), red_only)
    np.testing.assert_allclose(paid, quiet + [[both, 0.0]])
    # Off by default: no term at all.
    _, plain = core.step(tail_chase(), straight(CFG, tail_chase()), CFG, autoreset=False)
    assert "shot" not in plain.terms


def test_bait_term_pays_the_shot_at_an_enemy_committed_on_an_ally():
    from envs.config import RewardConfig

    rewards = RewardConfig(bait=5.0, advantage=0.0, closing=0.0)
    cfg = ScenarioConfig(n_red=2, n_blue=1, rewards=rewards)
    # All flying north at one speed, in a line: red 0 (the bait) leads, blue 0 150 m behind
    # it with red 0 in its nose and red 0's nose off it, red 1 150 m behind blue 0.
    line = [(0, 0), (0, -300), (0, -150)]

    def pay(s: BattleState, c: ScenarioConfig = cfg) -> tuple[list[list[float]], np.ndarray]:
        paid = []
        for _ in range(c.lock_steps):
            s, res = core.step(s, straight(c, s), c, autoreset=False)
            paid.append(res.terms["bait"][0].tolist())
        return paid, res.fired[0]

    quiet = [[0.0, 0.0, 0.0]] * (cfg.lock_steps - 1)
    paid, fired = pay(one_battle(cfg, line, [0.0, 0.0, 0.0]))
    # Red 1 and blue 0 fire together; only red 1's target was busy with an ally of its own.
    assert fired.tolist() == [False, True, True]
    np.testing.assert_allclose(paid, quiet + [[0.0, 5.0, 0.0]])
    # No bait: red 0 far away, the same shot at blue 0 pays nothing.
    alone = [(2000, 1200), (0, -300), (0, -150)]
    paid, fired = pay(one_battle(cfg, alone, [0.0, 0.0, 0.0]))
    assert fired[1] and not np.any(paid)
    # An unarmed blue 0 is committed to nothing: the shot at it pays nothing either.
    paid, fired = pay(one_battle(cfg, line, [0.0, 0.0, 0.0], missiles=[2, 2, 0]))
    assert fired.tolist() == [False, True, False] and not np.any(paid)
    # The bait's nose on blue 0: red 0 300 m ahead of it flying south, head-on.  Blue 0 is
    # not busy with a UAV that threatens it; all three fire, and no shot is paid.
    paid, fired = pay(one_battle(cfg, [(0, 150), (0, -300), (0, -150)], [180.0, 0.0, 0.0]))
    assert fired.all() and not np.any(paid)
    # Per team: blue's zero weight pays blue nothing; off by default, no term at all.
    red_only = cfg.model_copy(update={"blue_rewards": RewardConfig(advantage=0.0, closing=0.0)})
    paid, _ = pay(one_battle(red_only, line, [0.0, 0.0, 0.0]), red_only)
    np.testing.assert_allclose(paid, quiet + [[0.0, 5.0, 0.0]])
    _, plain = core.step(tail_chase(), straight(CFG, tail_chase()), CFG, autoreset=False)
    assert "bait" not in plain.terms


def test_shot_term_charges_the_par_for_a_jammed_shot_beyond_missile_reach():
    from envs.config import RewardConfig

    rewards = RewardConfig(shot=10.0, shot_par=0.3, advantage=0.0, closing=0.0)
    cfg = ScenarioConfig(n_red=1, n_blue=2, jam_range_error=0.9, rewards=rewards)
    # As in the beyond-reach test above: blue 1 jams red, whose target sits at 500 m.
    s = many(one_battle(cfg, [(0, -500), (0, 0), (-300, -500)], [0.0, 0.0, 0.0]), 500)
    a = straight(cfg, s)
    a[:, 2, 2] = 1.0
    fired = 0
    for _ in range(12):
        s, res = core.step(s, a, cfg, autoreset=False)
        fired += int(res.fired[:, 0].sum())
        pay = res.terms["shot"][:, 0]
        np.testing.assert_allclose(pay, np.where(res.fired[:, 0], -3.0, 0.0))
    assert fired > 0


def test_no_lock_or_shot_on_an_enemy_no_radar_has_detected():
    # The issue 19 reproduction: blue 0 flies 1000 m ahead of red (radar 800 m, no comm),
    # blue 1 jams red from 300 m off its wing with a 90% range error, so red's range to
    # blue 0 often reads inside the 350 m attack zone.  Red never detects blue 0: no lock,
    # no shot and no lock progress in any observation may come of it.
    cfg = ScenarioConfig(n_red=1, n_blue=2, jam_range_error=0.9, comm_range=0.0)
    base = one_battle(cfg, [(0, -1000), (0, 0), (-300, -1000)], [0.0, 0.0, 0.0])
    s = many(base, 2000)
    a = straight(cfg, s)
    a[:, 2, 2] = 1.0
    enemy = slice(10 + 1 * 7, None)  # red's two enemy slots, 9 features each
    jammed = 0
    for _ in range(12):
        s, res = core.step(s, a, cfg, autoreset=False)
        jammed += int(s.jammed[:, 0].sum())
        assert not s.lock[:, 0, 1].any()
        assert not res.fired[:, 0].any()
        slots = res.obs[:, 0, enemy].reshape(-1, 2, 9)
        assert not ((slots[..., 0] == 0) & (slots[..., 8] > 0)).any()
    assert jammed == 12 * 2000  # the jamming did corrupt every range red measured
    # The same geometry at 700 m, inside radar range: the corrupted range does lock on.
    near = many(one_battle(cfg, [(0, -700), (0, 0), (-300, -700)], [0.0, 0.0, 0.0]), 2000)
    fired = 0
    for _ in range(12):
        near, res = core.step(near, a, cfg, autoreset=False)
        fired += int(res.fired[:, 0].sum())
    assert fired > 0
