"""The results report's pipeline (docs/scripts/results_report.py) on one tiny Ray run.

The report's numbers come from long runs; here a run of a few episodes checks the plumbing:
training-stage checkpoints join the cross-play table as their own populations, the best
responses and the table are stored with the inputs they came from and reused while those
inputs stay the same, and recomputed when a checkpoint changes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from agents.behaviour import behaviour
from agents.evaluate import evaluate
from agents.run_config import RunConfig
from envs.config import ScenarioConfig
from envs.scripted import make_policy
from services.runtime.coordinator import RunCoordinator
from tests.helpers import docs_script
from tests.serving import small_run


@pytest.fixture(scope="module")
def report_module():
    with docs_script("results_report") as module:
        yield module


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """One MASAC-red against MADDPG-blue run with a checkpoint about every 8 episodes."""
    import ray

    from services.runtime.ray_runtime import ensure_ray

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("repro")
    cfg = small_run(name="mixed-s0", episodes=32, checkpoint_every=8, metrics_window=8)
    ensure_ray()
    try:
        RunCoordinator(RunConfig.model_validate(cfg), root / "mixed-s0").run()
    finally:
        ray.shutdown()
    return root


def test_stages_join_the_table_and_slow_steps_are_reused_until_inputs_change(
    runs, report_module, tmp_path, capsys, monkeypatch
):
    saved = sorted(int(p.stem[5:]) for p in (runs / "mixed-s0" / "checkpoints").glob("*.pt"))
    assert len(saved) >= 2 and saved[-1] >= 32
    near = min(saved[:-1], key=lambda e: abs(e - 12))  # the Ray run saves at 8 or a bit later
    entries, found = report_module.collect_policies(runs, (12, 10_000))
    assert [r["run"] for r in found] == ["mixed-s0"]
    named = {e["name"]: e["group"] for e in entries}
    # The final teams, those nearest to episode 12 (10,000 is nearest the final one: not
    # twice), and the scripted ladder.
    assert named == {
        "mixed-s0-red": "masac",
        f"mixed-s0-red-e{near}": "masac-e12",
        "mixed-s0-blue": "maddpg",
        f"mixed-s0-blue-e{near}": "maddpg-e12",
        "random": "scripted",
        "greedy": "scripted",
        "tactical": "scripted",
    }
    stage = next(e for e in entries if e["group"] == "masac-e12")
    assert stage["path"].endswith(f"ckpt-{near:08d}.pt") and stage["episode"] == near

    out, figures = tmp_path / "results.md", tmp_path / "figures"
    argv = [
        "--runs",
        str(runs),
        "--episodes",
        "2",
        "--stages",
        "12",
        "--br-episodes",
        "4",
        "--out",
        str(out),
        "--figures",
        str(figures),
    ]
    assert report_module.main(argv) == 0
    first = capsys.readouterr().out
    assert "reused" not in first
    text = out.read_text()
    assert "checkpoint nearest to episode 12" in text and f"mixed-s0-blue-e{near}" in text
    assert "MADDPG after episode 12" in text and "MASAC after episode 12" in text
    data = json.loads((figures / "results.json").read_text())
    groups = {p["rows_group"] + "/" + p["cols_group"] for p in data["crossplay"]["populations"]}
    assert "maddpg/maddpg-e12" in groups and "masac/masac-e12" in groups
    assert {b["target"] for b in data["exploitability"]} == {"mixed-s0-red", "mixed-s0-blue"}
    table = data["crossplay"]["table"]
    for b in data["exploitability"]:
        assert b["vs_target"]["episodes"] == 200  # 100 greedy battles on each side
        assert b["train_rewards"]["boundary"] > 0  # trained on the shaped reward
        # The best of the default 4 stages, chosen on other battles, is the one reported.
        assert len(b["snapshots"]) == 4 and b["chosen_episode"] in {
            s["episode"] for s in b["snapshots"]
        }
        assert f"episode {b['chosen_episode']} of 4 stages" in text
        # The table's best against the target: highest payoff, never the target's own run.
        best = report_module.table_best_response(table, b["target"])
        t = table["names"].index(b["target"])
        others = [
            table["payoff"][i][t] for i, n in enumerate(table["names"]) if "mixed-s0" not in n
        ]
        assert best["payoff"] == max(others) and "mixed-s0" not in best["name"]
        assert f"| {b['target']} | {best['name']} |" in text

    # The same inputs, the runs folder named relative to the working directory this time:
    # both slow steps are read back, and the report is the same.
    monkeypatch.chdir(runs.parent)
    assert report_module.main(["--runs", runs.name, *argv[2:]]) == 0
    out_again = capsys.readouterr().out
    assert out_again.count("reused") == 3  # two best responses, the table's pairs
    assert "reused 21 of 21 pairs" in out_again  # 7 policies
    assert json.loads((figures / "results.json").read_text())["crossplay"] == data["crossplay"]

    # A changed checkpoint file: what depends on it is computed again.
    final = runs / "mixed-s0" / "checkpoints" / f"ckpt-{saved[-1]:08d}.pt"
    st = final.stat()
    os.utime(final, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert report_module.main(argv) == 0
    again = capsys.readouterr().out
    # Both best responses' target is the final file; of the pairs, only the 10 among the
    # five policies that do not play from it (the two earlier teams and three rungs) stay.
    assert again.count("reused") == 1 and "reused 10 of 21 pairs" in again


def test_learn_vs_greedy_learner_overrides_are_validated_and_named(report_module):
    import learn_vs_greedy  # on the path while report_module is

    fast = {"precision": "bfloat16", "split_critic_input": "true"}
    run = learn_vs_greedy.run_config("masac", 6000, 0, "batched", None, fast)
    assert run.red.config.precision == "bfloat16" and run.red.config.split_critic_input is True
    assert run.red.config.batch_size == 256  # the recipe's other settings stay
    assert run.name == "vs-greedy-masac-batched-precision-bfloat16-split_critic_input-true"
    with pytest.raises(ValueError, match="precision"):
        learn_vs_greedy.run_config("masac", 6000, 0, "batched", None, {"precision": "fp8"})
    ramped = learn_vs_greedy.run_config("maddpg", 6000, 0, "batched", None, None, (0.2, 300))
    assert ramped.blue.strength_at(0) == pytest.approx(0.2) and ramped.blue.strength_at(300) == 1
    assert ramped.name == "vs-greedy-maddpg-batched-ramp0.2-300"


def test_learn_vs_greedy_scenario_overrides_reach_the_run_and_long_names_stay_apart(
    report_module,
):
    import learn_vs_greedy

    nearest = {"slot_order": "nearest"}
    run = learn_vs_greedy.run_config("maddpg", 6000, 0, "batched", None, None, None, nearest)
    assert run.scenario.slot_order == "nearest" and run.scenario.rewards.boundary == 0.5
    assert run.name == "vs-greedy-maddpg-batched-slot_order-nearest"
    longer = learn_vs_greedy.run_config("maddpg", 12000, 0, "batched", None, None, None, nearest)
    assert longer.name == run.name + "-e12000"  # another budget, another run folder and JSON
    with pytest.raises(ValueError, match="slot_order"):
        learn_vs_greedy.run_config(
            "maddpg", 10, 0, "batched", None, None, None, {"slot_order": "x"}
        )
    fast = {"precision": "bfloat16", "split_critic_input": "true", "critic_input": "all"}
    names = {
        learn_vs_greedy.run_config("maddpg", 6000, 0, "batched", None, fast, None, s).name
        for s in (nearest, {"slot_order": "index"})
    }
    assert len(names) == 2 and all(len(n) <= 100 for n in names)  # RunConfig's limit


def test_learn_vs_greedy_takes_list_values_for_a_teachers_columns(report_module):
    import learn_vs_greedy

    flags = {"teacher": "greedy", "teacher_dims": learn_vs_greedy.field_value("turn,thrust")}
    run = learn_vs_greedy.run_config("maddpg", 6000, 0, "batched", None, flags)
    assert run.red.config.teacher == "greedy"
    assert run.red.config.teacher_dims == ("turn", "thrust")
    assert run.teacher_actions
    assert run.name == "vs-greedy-maddpg-batched-teacher-greedy-teacher_dims-turn+thrust"
    assert learn_vs_greedy.field_value("bfloat16") == "bfloat16"
    again = learn_vs_greedy.run_config("maddpg", 6000, 1, "batched", None, flags)
    assert again.name == run.name + "-s1"  # another training seed, another run folder
    with pytest.raises(ValueError, match="teacher_dims"):
        learn_vs_greedy.run_config(
            "maddpg", 10, 0, "batched", None, {"teacher_dims": ["turn", "yaw"]}
        )


def test_learn_vs_greedy_compares_with_greedy_on_the_same_battles(report_module, monkeypatch):
    import learn_vs_greedy

    monkeypatch.setitem(learn_vs_greedy.EVALUATION, "episodes", 3)
    cfg = ScenarioConfig(n_red=2, n_blue=2, max_steps=40)
    baseline = learn_vs_greedy.greedy_baseline(cfg).as_dict()["total"]
    greedy = make_policy("greedy")
    direct = evaluate(greedy, greedy, cfg, episodes=3, seeds=(1001, 1002), both_sides=False)
    assert baseline == direct.as_dict()["total"] and baseline["episodes"] == 6


def test_learn_vs_greedy_evaluates_saved_teams_and_greedy_on_the_same_battles(
    report_module, tmp_path
):
    import learn_vs_greedy

    from agents.config import MADDPGConfig
    from agents.run_config import MADDPGTeam, ScriptedTeam
    from agents.trainer import LocalTrainer

    cfg = ScenarioConfig(n_red=2, n_blue=2, max_steps=20)
    small = MADDPGConfig(hidden=(8, 8), batch_size=16, update_every=16, warmup_steps=32)
    run = RunConfig(
        scenario=cfg,
        red=MADDPGTeam(config=small),
        blue=ScriptedTeam(name="greedy"),
        episodes=8,
        n_battles=4,
        checkpoint_every=0,
    )
    LocalTrainer(run, tmp_path).train()
    ckpt = tmp_path / "checkpoints" / "ckpt-00000008.pt"
    lines = list(learn_vs_greedy.evaluate_checkpoints([ckpt, ckpt], (7,)))
    assert [line["red"] for line in lines] == [str(ckpt), str(ckpt), "greedy"]  # one baseline
    assert lines[0] == lines[1] and all(line["episodes"] == 200 for line in lines)
    greedy = make_policy("greedy")
    direct = evaluate(greedy, greedy, cfg, episodes=200, seeds=(7,), both_sides=False)
    assert {k: v for k, v in lines[2].items() if k not in ("red", "action_mode")} == (
        direct.as_dict()["total"]
    )


def test_behaviour_probes_differ_only_in_jamming_with_a_shot(report_module):
    import behaviour as script  # docs/scripts/behaviour.py, on the path while report_module is

    cfg = ScenarioConfig(n_red=3, n_blue=3)
    greedy = make_policy("greedy")
    exposed = behaviour(script.probe("exposed"), greedy, cfg, battles=40, seed=2)["red"]
    unless = behaviour(script.probe("unless-shot"), greedy, cfg, battles=40, seed=2)["red"]
    assert exposed["jam_in_zone"] > 0.5 > 0.3 > unless["jam_in_zone"]
    assert unless["fired"] > 2 * exposed["fired"]
    held = behaviour(script.jammer_off(script.probe("exposed")), greedy, cfg, battles=10, seed=2)
    assert held["red"]["jam"] == 0.0 and held["red"]["fired"] > 0
