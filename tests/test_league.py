"""The opponent pool: sampling, snapshots, admission, eviction, acting and exact resume."""

import json

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from agents import checkpoint
from agents.evaluate import LearnerPolicy
from agents.league import LATEST, League, LeaguePlayer, SnapshotStack
from agents.run_config import LeagueTeam, MAPPOTeam, RunConfig
from agents.teams import build_controller, league_controller, team_seed
from agents.trainer import LocalTrainer
from envs import core
from envs.config import ScenarioConfig
from envs.scripted import make_policy

pytestmark = pytest.mark.in_process

SCEN = ScenarioConfig(n_red=2, n_blue=2, max_steps=30, action_mode="heading", slot_order="nearest")
MAPPO = {"kind": "mappo", "config": {"hidden": [16, 16], "segment_steps": 8, "epochs": 1}}


def play(league: League, member: str, outcomes: list[int]) -> None:
    for o in outcomes:
        league.record(member, o)


def weights_of(value: float) -> dict[str, np.ndarray]:
    return {"actor.w": np.full(3, value)}


def test_shares_go_to_latest_anchors_and_past_members_and_fall_back_when_a_group_is_empty():
    league = League(LeagueTeam(latest_share=0.2, anchor_share=0.3, sampler="uniform"))
    p = league.probabilities()
    # No snapshot yet: the past members' half goes to the anchors.
    assert p[LATEST] == pytest.approx(0.2)
    assert [p[f"anchor:{r}"] for r in ("random", "greedy", "tactical")] == pytest.approx(
        [0.8 / 3] * 3
    )
    league.offer(5000, weights_of(1.0))
    league.offer(10000, weights_of(2.0))
    p = league.probabilities()
    assert sum(p.values()) == pytest.approx(1.0)
    assert p["snapshot:5000"] == p["snapshot:10000"] == pytest.approx(0.25)
    assert p["anchor:greedy"] == pytest.approx(0.1)
    # "latest": every past battle against the newest snapshot.
    newest = League(LeagueTeam(sampler="latest", anchors=[], anchor_share=0.0, latest_share=0.5))
    newest.offer(5000, weights_of(1.0))
    newest.offer(10000, weights_of(2.0))
    assert newest.probabilities() == {LATEST: 0.5, "snapshot:5000": 0.0, "snapshot:10000": 0.5}


def test_pfsp_weighs_each_member_by_the_chosen_function_of_reds_live_score():
    cfg = LeagueTeam(latest_share=0.0, anchor_share=1.0, pfsp_weighting="hard", window=10)
    league = League(cfg)
    play(league, "anchor:random", [1] * 8)  # score (8 + 1) / 10 = 0.9
    play(league, "anchor:greedy", [1, -1, 0, 0])  # (1 + 1 + 1) / 6 = 0.5
    play(league, "anchor:tactical", [-1] * 8 + [1] * 12)  # window 10: all wins, 11/12
    scores = {m.id: m.score for m in league.by_kind("anchor")}
    assert scores == pytest.approx(
        {"anchor:random": 0.9, "anchor:greedy": 0.5, "anchor:tactical": 11 / 12}
    )
    hard = np.array([0.1**2, 0.5**2, (1 / 12) ** 2])
    p = league.probabilities()
    got = [p[f"anchor:{r}"] for r in ("random", "greedy", "tactical")]
    assert got == pytest.approx(hard / hard.sum())
    var = League(cfg.model_copy(update={"pfsp_weighting": "variance"}))
    var.members = league.members
    v = np.array([0.9 * 0.1, 0.25, 11 / 144])
    p = var.probabilities()
    assert [p[f"anchor:{r}"] for r in ("random", "greedy", "tactical")] == pytest.approx(
        v / v.sum()
    )
    # Totals count every battle, the window only the recent ones.
    t = {row["id"]: row for row in league.table()}["anchor:tactical"]
    assert (t["games"], t["wins"], t["losses"], t["recent_games"]) == (20, 12, 8, 10)


def test_a_full_pool_evicts_the_snapshot_red_beats_most_but_never_the_newest_or_an_anchor():
    league = League(LeagueTeam(anchors=["greedy"], max_members=3, snapshot_every=100))
    assert league.offer(100, weights_of(1.0)) == ("snapshot:100", [])
    assert league.offer(200, weights_of(2.0)) == ("snapshot:200", [])
    play(league, "snapshot:100", [1] * 5)
    play(league, "snapshot:200", [1] * 9)  # red beats 200 more, but it is the newest
    assert league.offer(300, weights_of(3.0)) == ("snapshot:300", ["snapshot:100"])
    assert [m.id for m in league.members.values()] == [
        LATEST,
        "anchor:greedy",
        "snapshot:200",
        "snapshot:300",
    ]
    assert "snapshot:100" in league.playable and "snapshot:100" not in league.weights
    assert league.offer(400, weights_of(4.0)) == ("snapshot:400", ["snapshot:200"])
    assert "snapshot:100" not in league.playable  # retired weights last one snapshot period
    kinds = [(e["event"], e["member"]) for e in league.events]
    assert kinds == [
        ("join", "snapshot:100"),
        ("join", "snapshot:200"),
        ("leave", "snapshot:100"),
        ("join", "snapshot:300"),
        ("leave", "snapshot:200"),
        ("join", "snapshot:400"),
    ]
    assert league.next_snapshot == 500


def test_the_gate_admits_only_a_snapshot_that_beats_the_previous_and_holds_the_anchors():
    league = League(LeagueTeam(anchors=["greedy"], gate="beats_previous", gate_tolerance=0.05))
    first, _ = league.offer(5000, weights_of(1.0), {"anchor:greedy": 0.70})
    assert first == "snapshot:5000"
    assert league.offer(10000, weights_of(2.0), {"previous": 0.45, "anchor:greedy": 0.9}) == (
        None,
        [],
    )
    assert league.offer(15000, weights_of(3.0), {"previous": 0.6, "anchor:greedy": 0.64}) == (
        None,
        [],
    )
    ok, _ = league.offer(20000, weights_of(4.0), {"previous": 0.6, "anchor:greedy": 0.66})
    assert ok == "snapshot:20000"
    refused = [e for e in league.events if e["event"] == "refused"]
    assert [e["member"] for e in refused] == ["snapshot:10000", "snapshot:15000"]
    assert "previous snapshot" in refused[0]["reason"] and "anchor:greedy" in refused[1]["reason"]


def test_the_book_survives_a_checkpoint_file_exactly(tmp_path):
    league = League(LeagueTeam(max_members=4, anchors=["greedy"], window=5))
    league.offer(5000, weights_of(1.5))
    league.offer(10000, weights_of(2.5))
    league.offer(15000, weights_of(3.5))  # evicts one: its weights are retired
    play(league, "anchor:greedy", [1, -1, 0, 1, 1, 1, -1])
    checkpoint.save({"league": league.state_dict()}, tmp_path / "l.pt")
    back = League(league.cfg)
    back.load_state_dict(checkpoint.load(tmp_path / "l.pt")["league"])
    assert back.table() == league.table() and back.events == league.events
    assert back.next_snapshot == league.next_snapshot
    assert back.playable.keys() == league.playable.keys()
    for k, w in league.playable.items():
        np.testing.assert_array_equal(back.playable[k]["actor.w"], w["actor.w"])


def small_league_run(episodes: int = 64, **league) -> RunConfig:
    return RunConfig(
        scenario=SCEN,
        red=MAPPO,
        blue={"kind": "league", "snapshot_every": 16, "max_members": 5, **league},
        episodes=episodes,
        n_battles=8,
        checkpoint_every=24,
        seed=5,
    )


def test_the_player_draws_each_battle_its_member_and_plays_it_as_that_member_would():
    run = small_league_run()
    red = build_controller(run.red, SCEN, "red", seed=team_seed(run.seed, "red"))
    blue = league_controller(run.blue, SCEN, red, 600)
    player: LeaguePlayer = blue.league
    league = League(run.blue)
    league.offer(16, red.learner.get_weights())
    other = {k: v + 0.3 * np.sign(v) for k, v in red.learner.get_weights().items()}
    league.offer(32, other)  # two snapshots: they act together, stacked
    probs = league.probabilities()
    player.sync(probs, league.playable)
    rng = np.random.default_rng(0)
    player.draw(np.arange(600), rng)
    counts = {m: np.mean(player.assigned == m) for m in probs}
    for m, p in probs.items():  # 600 draws: within 5 standard errors
        assert abs(counts[m] - p) <= 5 * np.sqrt(p * (1 - p) / 600) + 1e-9, m
    state = core.reset(SCEN, np.random.default_rng(1), 600)
    obs = core.observations(state, SCEN)
    acts = player.act(obs, state, np.random.default_rng(2))
    assert player._snapshot_stack() is not None
    builds = {"snapshot:16": red.learner, "snapshot:32": player.build(other), LATEST: red.learner}
    for member in ("anchor:greedy", "snapshot:16", "snapshot:32", LATEST):
        idx = np.flatnonzero(player.assigned == member)
        assert len(idx) > 0
        sub = state.take(idx)
        if member.startswith("anchor:"):
            want = make_policy("greedy")(sub, SCEN, "blue", np.random.default_rng(3))
        else:  # a red learner playing blue: the mirror, as evaluation plays a side swap
            want = LearnerPolicy(builds[member])(sub, SCEN, "blue", np.random.default_rng(3))
        np.testing.assert_allclose(acts[idx], want, atol=1e-5)
    assert not np.allclose(acts[player.assigned == "snapshot:32"][:5], 0.0)
    # "latest" is red as it trains: new weights play at once, the snapshots stay frozen.
    red.learner.set_weights({k: v * 1.5 for k, v in red.learner.get_weights().items()})
    again = player.act(obs, state, np.random.default_rng(2))
    idx = np.flatnonzero(player.assigned == LATEST)
    want = LearnerPolicy(red.learner)(state.take(idx), SCEN, "blue", np.random.default_rng(3))
    np.testing.assert_allclose(again[idx], want, atol=1e-5)
    assert not np.allclose(again[idx], acts[idx])
    frozen = player.assigned == "snapshot:16"
    np.testing.assert_allclose(again[frozen], acts[frozen], atol=1e-6)
    # A step in which only red itself is played (no snapshot has a battle): it still acts.
    player.sync({LATEST: 1.0}, league.playable)
    player.draw(np.arange(600), rng)
    assert set(player.assigned) == {LATEST}
    only = player.act(obs, state, np.random.default_rng(2))
    want = LearnerPolicy(red.learner)(state, SCEN, "blue", np.random.default_rng(3))
    np.testing.assert_allclose(only, want, atol=1e-5)


@pytest.mark.parametrize("kind", ["mappo", "maddpg"])
def test_a_snapshot_stack_plays_each_row_as_its_member_would_whatever_the_shares(kind):
    team = MAPPO if kind == "mappo" else {"kind": "maddpg", "config": {"hidden": [16, 16]}}
    red = RunConfig(scenario=SCEN, red=team).red
    learners = [build_controller(red, SCEN, "red", seed=k).learner for k in range(3)]
    for k, learner in enumerate(learners):
        if kind == "mappo":  # distinct input statistics, so that a lost normalisation shows
            learner.actor.update_inputs(torch.randn(64, learner.spec.obs_dim) * (k + 2) + k)
    stack = SnapshotStack(("a", "b", "c"), learners)
    # MAPPO's MLP policies stack into batched matmuls; MADDPG's actors are mapped by vmap.
    assert (stack.stacked is not None) == (kind == "mappo")
    state = core.reset(SCEN, np.random.default_rng(1), 13)
    obs = core.observations(state, SCEN)[:, learners[0].spec.own].astype(np.float32)
    member = np.array([1, 1, 0, 1, 2, 1, 1, 1, 2, 1, 1, 1, 2])  # shares 1, 9 and 3, mixed
    if kind == "mappo":  # uneven shares are cut into chunks, not padded to the largest
        assert stack.chunk_width(np.bincount(member)) < 9
    for rows_of in (member, np.array([2, 0, 2])):  # every member, then one of them absent
        got = stack.act(obs[: len(rows_of)], rows_of)
        for k, learner in enumerate(learners):
            rows = np.flatnonzero(rows_of == k)
            want = learner.act(obs[rows], False, np.random.default_rng(0))
            np.testing.assert_allclose(got[rows], want, atol=1e-5)
    if kind == "mappo":  # a member that keeps learning plays with its weights of the moment
        live = learners[2]
        stack = SnapshotStack(("a", "b"), learners[:2], live=live)
        assert stack.ids == ("a", "b", LATEST)
        before = stack.act(obs, member)
        opt = torch.optim.Adam(live.actor.parameters(), lr=0.05)
        for _ in range(3):  # an optimiser's in-place steps, as an update takes them
            opt.zero_grad()
            live.actor(torch.as_tensor(obs).transpose(0, 1)).square().sum().backward()
            opt.step()
        got = stack.act(obs, member)
        rows = np.flatnonzero(member == 2)
        want = live.act(obs[rows], False, np.random.default_rng(0))
        np.testing.assert_allclose(got[rows], want, atol=1e-5)
        assert not np.allclose(got[rows], before[rows], atol=1e-3)
        np.testing.assert_array_equal(got[member != 2], before[member != 2])


def test_a_league_run_snapshots_red_counts_every_member_and_resumes_exactly(tmp_path):
    run = small_league_run(gate="beats_previous", gate_battles=4)
    straight = LocalTrainer(run, tmp_path / "a")
    result = straight.train()
    league = straight.league
    snaps = [m.id for m in league.by_kind("snapshot")]
    assert snaps and all(s.startswith("snapshot:") for s in snaps)
    table = {row["id"]: row for row in league.table()}
    departed = sum(m.games for m in league.departed.values())
    assert sum(row["games"] for row in table.values()) + departed == result.episodes
    assert any(e.startswith("league: snapshot:") for e in result.events)
    # Resume from the checkpoint after the first snapshot: the same numbers to the end.
    first = LocalTrainer(run, tmp_path / "b")
    first.train(stop_at=24)
    payload = checkpoint.load(tmp_path / "b" / "checkpoints" / "ckpt-00000024.pt")
    assert json.loads(payload["league_battles"])["assigned"]
    resumed = LocalTrainer(run, tmp_path / "c")
    resumed.restore(payload)
    again = resumed.train()
    a = [(r.episode, r.red_return, r.red_critic_loss) for r in result.history]
    b = [(r.episode, r.red_return, r.red_critic_loss) for r in again.history]
    assert a == b
    assert resumed.league.table() == league.table()
    red_a = straight.teams["red"].learner.actor.parameters()
    red_b = resumed.teams["red"].learner.actor.parameters()
    assert all(torch.equal(x, y) for x, y in zip(red_a, red_b, strict=True))


def test_a_frozen_member_of_another_algorithm_or_network_is_refused_before_training(tmp_path):
    LocalTrainer(
        RunConfig(scenario=SCEN, red=MAPPO, blue={"kind": "scripted"}, episodes=8, n_battles=8),
        tmp_path / "src",
    ).train()
    ckpt = str(tmp_path / "src" / "checkpoints" / "ckpt-00000008.pt")
    wider = {**MAPPO, "config": {**MAPPO["config"], "hidden": [32, 32]}}
    with pytest.raises(
        ValueError,
        match=r"blue.frozen\[0\].checkpoint has hidden=\(16, 16\); the main team has \(32, 32\)",
    ):
        LocalTrainer(
            small_league_run(frozen=[{"checkpoint": ckpt}]).model_copy(
                update={"red": MAPPOTeam.model_validate(wider)}
            )
        )
    with pytest.raises(ValueError, match=r"blue.frozen\[0\].checkpoint holds a mappo team"):
        LocalTrainer(
            small_league_run(frozen=[{"checkpoint": ckpt}]).model_copy(
                update={"red": RunConfig().red}
            )
        )
    with pytest.raises(ValueError, match=r"blue.frozen\[0\].checkpoint: no checkpoint at"):
        LocalTrainer(small_league_run(frozen=[{"checkpoint": str(tmp_path / "gone.pt")}]))
    # The member that fits joins the pool and plays.
    ok = LocalTrainer(small_league_run(frozen=[{"checkpoint": ckpt}], episodes=16))
    ok.train()
    assert ok.league.members["frozen:0"].games > 0


@pytest.mark.parametrize(
    ("blue", "message"),
    [
        (
            {"latest_share": 0.7, "anchor_share": 0.5},
            r"latest_share \+ anchor_share must be at most 1",
        ),
        ({"anchors": ["boss"]}, r"anchors\.0"),
        ({"max_members": 0}, r"max_members must be between 1 and 64, got 0"),
        ({"max_members": 3}, r"max_members must be at least 4"),
        (
            {"anchors": [], "anchor_share": 0, "snapshot_every": 0, "latest_share": 0},
            r"the pool is empty",
        ),
        ({"anchors": [], "anchor_share": 0.3}, r"anchor_share is 0.3 but anchors is empty"),
        ({"sampler": "elo"}, r"sampler"),
    ],
)
def test_bad_league_configs_are_refused_with_the_field_named(blue, message):
    with pytest.raises(ValidationError, match=message):
        RunConfig(red=MAPPO, blue={"kind": "league", **blue})


def test_a_league_needs_a_learning_red_team_and_equal_sides():
    with pytest.raises(ValidationError, match=r"blue is a league, so red must learn"):
        RunConfig(red={"kind": "scripted"}, blue={"kind": "league"})
    with pytest.raises(ValidationError, match=r"red.kind must not be 'league'"):
        RunConfig(red={"kind": "league"}, blue=MAPPO)
    with pytest.raises(ValidationError, match=r"a league needs equal teams"):
        RunConfig(scenario={"n_red": 3, "n_blue": 2}, red=MAPPO, blue={"kind": "league"})


@pytest.mark.parametrize(
    ("kind", "network"),
    [("maddpg", None), ("masac", None), ("ippo", None), ("mappo", "slots")],
)
def test_every_learning_algorithm_trains_against_a_league_of_its_snapshots(kind, network, tmp_path):
    config: dict = {"hidden": [16, 16]}
    if network is not None:  # the set encoder's snapshots act stacked too
        config["network"] = network
    if kind in ("maddpg", "masac"):
        config.update(batch_size=64, update_every=8, warmup_steps=64)
    else:
        config.update(segment_steps=8, epochs=1)
    run = RunConfig(
        scenario=SCEN,
        red={"kind": kind, "config": config},
        blue={"kind": "league", "snapshot_every": 8, "max_members": 6, "anchors": ["greedy"]},
        episodes=48,
        n_battles=8,
        replay={"capacity": 5000},
        checkpoint_every=0,
    )
    trainer = LocalTrainer(run, tmp_path)
    result = trainer.train()
    assert result.updates["red"] > 0
    snaps = trainer.league.by_kind("snapshot")
    assert len(snaps) >= 2  # so the stacked pass played
    assert sum(m.games for m in snaps) > 0
