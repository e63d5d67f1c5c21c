"""docs/scripts/onpolicy.py, which makes the MAPPO results of docs/agents.md: a small preset run
trained, its final team evaluated on held-out battles, its checkpoints drawn as a curve, and
the table that checks the issue's bars."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from tests.helpers import docs_script

pytestmark = pytest.mark.in_process


@pytest.fixture(scope="module")
def onpolicy():
    with docs_script("onpolicy") as module:
        yield module


def total(wins: int, draws: int, losses: int) -> dict:
    n = wins + draws + losses
    return {
        "wins": wins,
        "draws": draws,
        "losses": losses,
        "episodes": n,
        "win_rate": wins / n,
        "win_rate_ci95": [0.0, 1.0],
        "loss_rate_ci95": [0.0, 1.0],
    }


def test_the_bars_are_the_issues(onpolicy) -> None:
    assert onpolicy.meets_target("greedy", total(60, 20, 20)) is True
    assert onpolicy.meets_target("greedy", total(60, 19, 21)) is False  # 21% losses
    assert onpolicy.meets_target("greedy", total(59, 31, 10)) is False  # 59% wins
    assert onpolicy.meets_target("tactical", total(45, 20, 35)) is True
    assert onpolicy.meets_target("tactical", total(45, 21, 36)) is False  # 9 points
    assert onpolicy.meets_target("random", total(1, 0, 0)) is None
    # issue 18's league bar: 70% wins against every rung, whatever the losses.
    for rung in ("random", "greedy", "tactical"):
        assert onpolicy.meets_target(rung, total(70, 0, 30), "league") is True
        assert onpolicy.meets_target(rung, total(69, 31, 0), "league") is False
    with pytest.raises(ValueError, match="bar must be one of"):
        onpolicy.meets_target("greedy", total(1, 0, 0), "paper")


def test_train_evaluate_curve_table_and_figure(onpolicy, tmp_path: Path, capsys) -> None:
    torch.set_num_threads(1)
    folder = onpolicy.train(
        "mappo-vs-greedy",
        3,
        tmp_path,
        local=True,
        episodes=96,
        fields={"n_battles": 32, "checkpoint_every": 48, "keep_checkpoints": 0},
        red={"lr_anneal_steps": 0},
    )
    assert folder == tmp_path / "mappo-vs-greedy-s3"
    saved = json.loads((folder / "config.json").read_text())
    assert saved["n_battles"] == 32 and saved["seed"] == 3
    assert saved["red"]["config"]["lr_anneal_steps"] == 0
    assert len(onpolicy.checkpoints(folder)) >= 2

    jsonl = tmp_path / "evaluation.jsonl"
    onpolicy._append(jsonl, onpolicy.evaluate_run(folder, 20, 2, ("greedy", "tactical")))
    rows = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert [r["opponent"] for r in rows] == ["greedy", "tactical"]
    for row in rows:
        assert row["algorithm"] == "mappo" and row["seed"] == 3
        assert row["eval_seeds"] == [onpolicy.EVAL_SEED, onpolicy.EVAL_SEED + 1]
        assert row["result"]["total"]["episodes"] == 40  # 10 per seed and side
        assert row["result"]["as_blue"] is not None  # both sides
        assert row["rung_against_itself"]["total"]["episodes"] == 40
        assert row["wall_s"] > 0 and row["env_steps"] > 0
    # The preset's MLP is refused a battle of another size; a set encoder plays one.
    with pytest.raises(ValueError, match="only a team trained with network='slots'"):
        list(onpolicy.evaluate_run(folder, 4, 1, ("greedy",), {"n_red": 3, "n_blue": 3}))
    slots = onpolicy.train(
        "mappo-vs-greedy",
        4,
        tmp_path,
        local=True,
        episodes=32,
        fields={"n_battles": 32, "checkpoint_every": 0},
        red={"network": "slots", "slot_width": 8},
    )
    (other,) = onpolicy.evaluate_run(slots, 4, 1, ("greedy",), {"n_red": 3, "n_blue": 3})
    assert other["scenario"] == {"n_red": 3, "n_blue": 3} and "scenario" not in rows[0]
    assert other["result"]["total"]["episodes"] == 8
    text = onpolicy.table(rows + rows[:1])  # a repeated evaluation is one row
    body = text.splitlines()[2:]
    assert len(body) == 2 and all(line.startswith("| mappo-vs-greedy-s3 | 3 |") for line in body)
    assert body[0].split("|")[5].strip() == "greedy"
    # The command reads several files in order, and checks the bar it is asked for.
    first, second = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    onpolicy._append(first, iter(rows[:1]))
    onpolicy._append(second, iter(rows[1:]))
    capsys.readouterr()
    assert onpolicy.main(["table", "--jsonl", str(first), str(second), "--bar", "league"]) == 0
    league = capsys.readouterr().out.splitlines()[2:]
    assert len(league) == 2
    for line in league:
        cells = [c.strip() for c in line.split("|")]
        rung = cells[5]
        total_ = next(r for r in rows if r["opponent"] == rung)["result"]["total"]
        wins = total_["wins"] / total_["episodes"]
        assert cells[-2] == ("yes" if wins >= 0.70 else "no"), line

    curve = tmp_path / "curve.jsonl"
    onpolicy._append(curve, onpolicy.curve_points(folder, 10))
    points = [json.loads(line) for line in curve.read_text().splitlines()]
    assert len(points) == len(onpolicy.checkpoints(folder))
    walls = [p["wall_s"] for p in points]
    assert walls == sorted(walls) and walls[0] > 0
    assert len({p["greedy_self_win_rate"] for p in points}) == 1
    assert {onpolicy.recipe_label(p) for p in points} == {"mappo (mlp, capped: the presets)"}
    older = {"algorithm": "mappo", "network": "mlp"}  # points written before max_log_std
    assert onpolicy.recipe_label(older) == "mappo (mlp, uncapped)"
    assert onpolicy.recipe_label({**older, "network": "slots"}) == "mappo (set encoder)"
    assert onpolicy.recipe_label({"algorithm": "masac", "network": "mlp"}) == "masac"
    png = onpolicy.figure(points, tmp_path / "tts.png")
    assert png.stat().st_size > 10_000

    # Selection by validation: the last checkpoints on seeds apart from the held-out ones.
    *scored, best = onpolicy.validation_points(folder, "tactical", 8, 2)
    assert [r["checkpoint"] for r in scored] == [p.name for p in onpolicy.checkpoints(folder)[-2:]]
    for r in scored:
        assert r["validation_seeds"] == [onpolicy.EVAL_SEED + 100, onpolicy.EVAL_SEED + 101]
        assert r["battles"] == 16 and r["wins"] + r["draws"] + r["losses"] == 16
        assert r["margin"] == (r["wins"] - r["losses"]) / 16
    assert best["margin"] == max(r["margin"] for r in scored)
    assert Path(best["best"]).is_file() and Path(best["best"]).name == best["checkpoint"]
    # The baseline on the same battles: the rung against itself, even by the mirror.
    itself = best["rung_against_itself"]
    assert itself["episodes"] == 16 and itself["wins"] == itself["losses"]
    assert itself["wins"] + itself["draws"] + itself["losses"] == 16

    # Missiles of the final team and of the rung, as red, on the same validation battles.
    shots = tmp_path / "shots.jsonl"
    assert onpolicy.main(["shots", str(folder), "--battles", "6", "--jsonl", str(shots)]) == 0
    (row,) = [json.loads(line) for line in shots.read_text().splitlines()]
    assert row["opponent"] == "tactical" and row["checkpoint"] == kept_last(onpolicy, folder)
    for block in (row["team"], row["rung_against_itself"]):
        assert sum(block["red_wdl"]) == 6 and set(block) >= {"red", "blue", "mean_length"}

    # The checkpoints nearest given episodes, with the Gaussians' stds they had grown to.
    kept = onpolicy.checkpoints(folder)
    near = onpolicy.nearest_checkpoints(folder, [0, 10_000])
    assert near == [kept[0], kept[-1]]
    row = onpolicy.validation_row(near[-1], "tactical", 8)
    std = onpolicy.checkpoint.load(near[-1])  # the checkpoint's own log-stds
    log_std = std["teams"]["red"]["modules"]["actor"]["log_std"]
    assert row["std"] == pytest.approx(log_std.exp().tolist())


def kept_last(onpolicy, folder: Path) -> str:
    return onpolicy.checkpoints(folder)[-1].name


def test_shot_counts_add_up_and_follow_the_rules(onpolicy) -> None:
    """Each side's missiles: hits among shots, jammed shots among shots, none without
    missiles, and none jammed where no jammer reaches."""
    from envs.config import ScenarioConfig
    from envs.scripted import make_policy

    greedy = make_policy("greedy")
    rules = ScenarioConfig()
    c = onpolicy.shot_counts(greedy, greedy, rules, 20, 9100)
    assert sum(c["red_wdl"]) == 20 and 0 < c["mean_length"] <= rules.max_steps
    for side in ("red", "blue"):
        s = c[side]
        assert 0 < s["fired"] <= 20 * rules.n_red * rules.missiles
        assert s["hit"] <= s["fired"] and s["hit_jammed"] <= s["hit"]
        assert s["hit_jammed"] <= s["fired_jammed"] <= s["fired"]
        assert s["hit_tail"] <= s["fired_tail"] <= s["fired"] and s["beyond"] <= s["fired"]
        rates = c[f"{side}_rates"]
        assert rates["hit_rate"] == s["hit"] / s["fired"]
        assert rates["jammed_share"] == s["fired_jammed"] / s["fired"]
        # Greedy never switches its jammer on: no shot is jammed, by its target or anyone.
        assert s["fired_jammed"] == s["jammed_by_target"] == 0, side
        assert 0 <= s["at_unarmed"] <= s["fired"], side
        assert s["committed_hit"] <= s["at_committed"] <= s["fired"], side
        assert s["committed_jammed_by_target"] <= s["committed_jammed"] == 0, side
    side = {"fired": 10, "hit": 4, "fired_jammed": 6, "hit_jammed": 1, "fired_tail": 5}
    side |= {"hit_tail": 3, "beyond": 2, "jammed_by_target": 3, "at_unarmed": 1}
    side |= {"at_committed": 4, "committed_jammed": 2, "committed_jammed_by_target": 1}
    side |= {"committed_hit": 1}
    assert onpolicy.shot_rates(side) == {
        "hit_rate": 0.4,
        "jammed_share": 0.6,
        "hit_rate_jammed": 1 / 6,
        "hit_rate_unjammed": 0.75,
        "tail_share": 0.5,
        "hit_rate_tail": 0.6,
        "beyond_share": 0.2,
        "by_target_share": 0.5,
        "at_unarmed_share": 0.1,
        "committed_share": 0.4,
        "committed_jammed_share": 0.5,
        "committed_by_target_share": 0.5,
        "hit_rate_committed": 0.25,
    }
    # Against tactical, which jams whenever a nose is on it without a clean shot of its own,
    # some of greedy's shots are jammed by the target itself, and never more than are jammed.
    tactical = make_policy("tactical")
    against = onpolicy.shot_counts(greedy, tactical, rules, 20, 9100)["red"]
    assert 0 < against["jammed_by_target"] <= against["fired_jammed"]
    # A committed tactical UAV has a clean shot, so it does not jam: far fewer of the shots
    # at committed targets are jammed by their target than of the shots at any target.
    by_target = against["jammed_by_target"] / against["fired"]
    assert against["at_committed"] > 0
    assert against["committed_jammed_by_target"] / against["at_committed"] < by_target / 2
    # With one missile a UAV, a target is unarmed once it has fired: some shots are at one.
    single = onpolicy.shot_counts(
        greedy, greedy, rules.model_copy(update={"missiles": 1}), 20, 9100
    )
    assert all(0 < single[side]["at_unarmed"] <= single[side]["fired"] for side in ("red", "blue"))
    unjammed = onpolicy.shot_counts(
        greedy, greedy, rules.model_copy(update={"jam_range": 0.0}), 20, 9100
    )
    for side in ("red", "blue"):
        assert unjammed[side]["fired"] > 0 and unjammed[side]["fired_jammed"] == 0, side
        # Unjammed, every lock is on the true range: no shot beyond the missile's reach.
        assert unjammed[side]["beyond"] == 0, side
    # Missiles that hit only from the tail (p_hit 0): every hit is a tail hit, some tail
    # shots are fired, and a zone no shot can sit in (a zero-width cone) has none.
    tail_only = onpolicy.shot_counts(
        greedy, greedy, rules.model_copy(update={"p_hit": 0.0}), 20, 9100
    )
    for side in ("red", "blue"):
        s = tail_only[side]
        assert s["fired_tail"] > 0 and s["hit"] == s["hit_tail"], side
    no_cone = rules.model_copy(update={"vulnerable_half_angle": 1e-9})
    assert onpolicy.shot_counts(greedy, greedy, no_cone, 4, 9100)["red"]["fired_tail"] == 0
    unarmed = onpolicy.shot_counts(
        greedy, greedy, rules.model_copy(update={"missiles": 0}), 4, 9100
    )
    assert unarmed["red"]["fired"] == unarmed["blue"]["fired"] == 0
    assert math.isnan(unarmed["red_rates"]["hit_rate"])  # no missile, no rate


def test_a_committed_target_holds_an_enemy_in_its_zone_whose_nose_is_off_it(onpolicy) -> None:
    """onpolicy.committed_targets on hand-placed UAVs (compass headings, 1 vs 2): blue 0 at
    the origin flying east, red 0 200 m east of it flying east (in blue 0's zone, its nose
    off blue 0), red 1 300 m north of it."""
    import numpy as np

    from envs import core
    from envs.config import ScenarioConfig

    cfg = ScenarioConfig(n_red=2, n_blue=1)
    ac = core.tables(cfg).ac
    state = core.reset(cfg, np.random.default_rng(0), 1)
    state.pos[0] = [[200.0, 0.0], [0.0, 300.0], [0.0, 0.0]]
    state.heading[0] = np.pi / 2

    def committed() -> np.ndarray:
        return onpolicy.committed_targets(state, ac, cfg.n_red)[0]

    expected = np.zeros((3, 3), dtype=bool)
    expected[2, 0] = True  # blue 0 on red 0 only: red 1 sits outside its cone
    np.testing.assert_array_equal(committed(), expected)
    state.heading[0, 0] = -np.pi / 2  # red 0 turns its nose onto blue 0: a threat, no commit
    assert not committed().any()
    state.heading[0, 0] = np.pi / 2
    state.pos[0, 0] = [400.0, 0.0]  # beyond the 350 m attack range
    assert not committed().any()
    state.pos[0, 0] = [200.0, 0.0]
    state.missiles[0, 2] = 0  # an unarmed UAV has no shot to commit to
    assert not committed().any()


def test_tail_discipline_takes_its_shots_from_the_tail(tmp_path: Path) -> None:
    """docs/scripts/shot_probe.py: tactical with tail discipline fires far more of its shots
    from its targets' tails than tactical does, and fewer shots in all."""
    with docs_script("shot_probe") as probe:
        out = tmp_path / "probe.jsonl"
        assert probe.main(["--battles", "40", "--jsonl", str(out)]) == 0
    rows = {r["red"]: r["team"] for r in map(json.loads, out.read_text().splitlines())}
    assert list(rows) == [
        "tactical",
        "tail discipline",
        "tail discipline while jammed",
        "escort jamming",
    ]
    plain, disciplined = rows["tactical"], rows["tail discipline"]
    assert sum(disciplined["red_wdl"]) == 40
    assert disciplined["red_rates"]["tail_share"] > 2 * plain["red_rates"]["tail_share"]
    assert disciplined["red"]["fired"] < plain["red"]["fired"]
    # Declining only while jammed declines less: more shots than the full discipline.
    assert rows["tail discipline while jammed"]["red"]["fired"] >= disciplined["red"]["fired"]


def test_escort_jamming_jams_only_idle_uavs_near_an_enemy_an_ally_is_locking() -> None:
    """docs/scripts/shot_probe.py: red 0 locks blue 0; red 1 (no lock, 300 m from blue 0)
    jams, red 2 (no lock, 900 m away) keeps tactical's switch, and red 0 keeps its lock."""
    import numpy as np

    from envs import core, scripted
    from envs.config import ScenarioConfig

    with docs_script("shot_probe") as probe:
        escort = probe.escort_jamming(400.0)
    cfg = ScenarioConfig(n_red=3, n_blue=1, action_mode="heading")
    state = core.reset(cfg, np.random.default_rng(0), 1)
    # Blue 0 at the origin flying east (compass headings), red 0 on its tail, red 1 and 2
    # abeam of it flying east too: nobody's nose is on a red UAV, so tactical jams none.
    state.pos[0] = [[-300.0, 0.0], [0.0, 300.0], [0.0, -900.0], [0.0, 0.0]]
    state.heading[0] = np.pi / 2
    state.range_meas[0] = np.linalg.norm(state.pos[0][:, None] - state.pos[0][None], axis=-1)
    state.picture[0] = False
    state.picture[0, :3, 3] = True
    state.lock[0] = 0
    state.lock[0, 0, 3] = 1
    rng = np.random.default_rng(1)
    plain = scripted.make_policy("tactical")(state, cfg, "red", np.random.default_rng(1))
    act = escort(state, cfg, "red", rng)
    assert act[0, 1, 2] == 1.0 and plain[0, 1, 2] == -1.0  # idle and near: jams
    assert act[0, 2, 2] == plain[0, 2, 2]  # idle and far: tactical's own switch
    assert act[0, 0, 2] == plain[0, 0, 2] == -1.0  # the locking UAV never jams its lock away
    np.testing.assert_array_equal(act[..., :2], plain[..., :2])  # only the jammer changes


def test_league_table_of_a_run_folder(onpolicy, tmp_path: Path) -> None:
    torch.set_num_threads(1)
    folder = onpolicy.train(
        "league-mappo",
        1,
        tmp_path,
        local=True,
        episodes=96,
        fields={"n_battles": 32, "checkpoint_every": 48},
        blue={"snapshot_every": 32, "max_members": 5},
    )
    text = onpolicy.league_table(folder)
    assert text.startswith("league-mappo-s1 at episode 96")
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    ids = [r.split("`")[1] for r in rows]
    assert ids[:4] == ["latest", "anchor:random", "anchor:greedy", "anchor:tactical"]
    assert any(i.startswith("snapshot:") for i in ids)
    battles = sum(int(r.split("|")[3]) for r in rows)
    assert battles == 96  # every battle counted against its member, left ones too
    with pytest.raises(SystemExit, match="not a league"):
        onpolicy.league_table(
            onpolicy.train(
                "mappo-vs-greedy", 1, tmp_path, local=True, episodes=32, fields={"n_battles": 32}
            )
        )


def test_exploit_trains_a_best_response_against_a_runs_team(onpolicy, tmp_path: Path) -> None:
    torch.set_num_threads(1)
    folder = onpolicy.train(
        "mappo-vs-greedy", 2, tmp_path, local=True, episodes=32, fields={"n_battles": 16}
    )
    out = tmp_path / "exploit.jsonl"
    args = ["exploit", str(folder), "--episodes", "32", "--snapshots", "2", "--battles", "4"]
    assert onpolicy.main([*args, "--seeds", "2", "--n-battles", "16", "--jsonl", str(out)]) == 0
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert row["run"] == "mappo-vs-greedy-s2" and row["algorithm"] == "mappo"
    assert row["learner"] == "mappo" and row["episodes"] >= 32
    assert row["target"]["checkpoint"].endswith(row["checkpoint"])
    assert [s["episode"] for s in row["snapshots"]] == [16, 32]  # two legs, each picked from
    assert row["chosen_episode"] in (16, 32)
    for played in ("vs_target", "target_self_play"):  # 2 per seed and side, 2 seeds
        assert sum(row[played][k] for k in ("wins", "draws", "losses")) == 8


def test_metagame_plays_every_pair_and_solves_its_nash(onpolicy, tmp_path: Path) -> None:
    torch.set_num_threads(1)
    folder = onpolicy.train(
        "mappo-vs-greedy", 4, tmp_path, local=True, episodes=16, fields={"n_battles": 16}
    )
    out = tmp_path / "game.json"
    args = ["metagame", "random", "tactical", str(folder), "--battles", "8", "--seeds", "2"]
    assert onpolicy.main([*args, "--json", str(out)]) == 0
    game = json.loads(out.read_text())
    assert game["names"][:2] == ["random", "tactical"]
    assert game["names"][2].startswith("mappo-vs-greedy-s4@")
    assert game["battles_per_side"] == 8 and game["eval_seeds"] == [9000, 9001]
    m = game["payoff"]
    for i in range(3):
        assert m[i][i] == 0.0
        for j in range(3):
            assert m[i][j] == pytest.approx(-m[j][i])
            if i != j:
                played = game["results"][i][j]
                assert played["wins"] + played["draws"] + played["losses"] == 16
    assert sum(game["nash"]) == pytest.approx(1.0) and min(game["nash"]) >= -1e-9
    # the equilibrium's guarantee: no policy does better than the value against it
    worst = min(sum(w * m[i][j] for i, w in enumerate(game["nash"])) for j in range(3))
    assert worst == pytest.approx(game["value"], abs=1e-6)
    other = onpolicy.train(
        "mappo-vs-greedy",
        5,
        tmp_path,
        local=True,
        episodes=16,
        fields={"n_battles": 16, "scenario": {"max_steps": 50}},
    )
    with pytest.raises(SystemExit, match="scenario differs"):
        onpolicy.metagame(["random", str(folder), str(other)], 8, 2)
    # ":blue" takes a run's blue team (a self-play run has two learning teams).
    selfplay = onpolicy.train(
        "mappo-selfplay", 6, tmp_path, local=True, episodes=16, fields={"n_battles": 16}
    )
    both = onpolicy.metagame(["greedy", str(selfplay), f"{selfplay}:blue"], 8, 2)
    assert both["names"][1:] == [f"{selfplay.name}@16", f"{selfplay.name}@16:blue"]
    assert both["results"][1][2]["episodes"] == 16
    # --first-only: the first policy's pairings alone, nothing else played, no equilibrium.
    row = tmp_path / "row.json"
    args = ["metagame", "greedy", "random", str(selfplay), "--battles", "8", "--seeds", "2"]
    assert onpolicy.main([*args, "--first-only", "--json", str(row)]) == 0
    pairings = json.loads(row.read_text())
    assert pairings["nash"] is None and pairings["value"] is None
    assert [r is None for r in pairings["results"][0]] == [True, False, False]
    assert pairings["results"][1][2] is None and pairings["results"][2][1] is None
    assert pairings["results"][2][0]["episodes"] == 16  # mirrored for the other side


def test_steps_trains_the_learning_tests_run_and_plays_it_at_each_mark(onpolicy) -> None:
    rows = onpolicy.learning_steps(0, [30_000, 10_000], {"max_log_std": 0.0}, battles=4)
    segment = 256 * 32  # battles times segment steps: what one collection plays
    for row, mark in zip(rows, [10_000, 30_000], strict=True):
        assert mark <= row["env_steps"] < mark + segment
    for row in rows:
        assert row["seed"] == 0 and row["red"] == {"max_log_std": 0.0}
        assert (
            row["total"]["episodes"] == row["greedy_itself"]["episodes"] == 16
        )  # 2 seeds, 2 sides
        assert row["greedy_itself"]["wins"] == row["greedy_itself"]["losses"]  # the mirror


def test_kill_race_model_against_hand_computed_values(tmp_path: Path) -> None:
    """docs/scripts/kill_race.py: battles as a race of two Poisson kill counts."""
    with docs_script("kill_race") as kr:
        # Against a side that never hits, red wins unless it scores nothing: 1 - e^-l.
        win, draw, loss = kr.race(1.6, 0.0)
        assert win == pytest.approx(1 - math.exp(-1.6)) and loss == pytest.approx(0.0)
        assert draw == pytest.approx(math.exp(-1.6))
        # Equal rates: P(equal) is the Skellam mass at 0, e^-2 I0(2) at rate 1 a side.
        win, draw, loss = kr.race(1.0, 1.0)
        assert win == pytest.approx(loss) and draw == pytest.approx(math.exp(-2) * 2.2795853, 1e-6)
        # The two inverses hit the target they were asked for.
        red = kr.needed(1.2, 0.7)
        assert kr.race(red, 1.2)[0] == pytest.approx(0.7, abs=1e-9) and red > 1.2
        blue = kr.conceded(1.6, 0.7)
        assert kr.race(1.6, blue)[0] == pytest.approx(0.7, abs=1e-9) and 0 < blue < 1.6
        assert kr.conceded(1.0, 0.7) is None  # 1 - e^-1 = 63% even against no hits
        # Rows of onpolicy.py shots: each run once, the rung against itself once.
        team = {"red": {"hit": 160}, "blue": {"hit": 120}, "red_wdl": [50, 20, 30]}
        itself = {"red": {"hit": 130}, "blue": {"hit": 130}, "red_wdl": [37, 25, 38]}
        path = tmp_path / "shots.jsonl"
        common = {"opponent": "tactical", "team": team, "rung_against_itself": itself}
        lines = [{"run": f"run-s{s}", **common} for s in (0, 1)]
        path.write_text("".join(json.dumps(x) + "\n" for x in lines))
        rows = kr.rows_of([path])
        assert [r["label"] for r in rows] == ["run-s0", "tactical (itself)", "run-s1"]
        result = kr.analyse(rows[0], 0.7)
        assert (result["red_kills"], result["blue_kills"]) == (1.6, 1.2)
        assert result["battle_wdl"] == [0.5, 0.2, 0.3]
        assert result["model_wdl"] == pytest.approx(list(kr.race(1.6, 1.2)))
        assert "| run-s0 | 100 | 1.60 | 1.20 |" in kr.table([result], 0.7)
