"""``swarm train --local``: a short run end to end, resume, and refusals."""

import json

import pytest

from services.cli import main

SMALL_RUN = {
    "name": "tiny",
    "scenario": {"n_red": 2, "n_blue": 2, "max_steps": 20},
    "red": {
        "kind": "masac",
        "config": {"hidden": [16, 16], "batch_size": 32, "update_every": 8, "warmup_steps": 32},
    },
    "blue": {"kind": "scripted", "name": "random"},
    "episodes": 8,
    "n_battles": 4,
    "replay": {"capacity": 2000},
    "checkpoint_every": 4,
}


def write(tmp_path, run=SMALL_RUN):
    path = tmp_path / "run.json"
    path.write_text(json.dumps(run))
    return path


def test_train_local_writes_a_run_folder_and_resumes(tmp_path, capsys):
    cfg, out = write(tmp_path), tmp_path / "out"
    assert main(["train", "--local", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert "8 episodes" in capsys.readouterr().out
    assert (out / "config.json").is_file() and (out / "metrics.csv").is_file()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "ckpt-00000004.pt",
        "ckpt-00000008.pt",
    ]
    # Again into the same folder: refused without --resume.
    assert main(["train", "--local", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    more = write(tmp_path, {**SMALL_RUN, "episodes": 12})
    code = main(
        ["train", "--local", "--config", str(more), "--out", str(out), "--resume", "--quiet"]
    )
    assert code == 0  # extending a run: only the episode budget may differ
    assert "resumed from" in capsys.readouterr().out
    assert len((out / "metrics.csv").read_text().strip().splitlines()) == 1 + 12
    other = write(tmp_path, {**SMALL_RUN, "seed": 5})
    code = main(
        ["train", "--local", "--config", str(other), "--out", str(out), "--resume", "--quiet"]
    )
    assert code == 2
    assert "another run configuration" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--preset", "paper-ppo"], "invalid choice: 'paper-ppo'"),
        (["--preset", "paper-maddpg", "--workers", "0"], "between 1 and 1024"),
        (["--local", "--preset", "paper-maddpg", "--episodes", "0"], "between 1 and"),
    ],
)
def test_train_bad_input_exits_2_naming_the_option(args, message, capsys):
    assert main(["train", *args]) == 2
    assert message in capsys.readouterr().err


def test_train_bad_config_names_the_field(tmp_path, capsys):
    bad = write(tmp_path, {**SMALL_RUN, "red": {"kind": "masac", "config": {"gamma": 2}}})
    assert main(["train", "--local", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "gamma must be between 0 and 1" in capsys.readouterr().err
    bad = write(tmp_path, {**SMALL_RUN, "blue": {"kind": "ppo"}})
    assert main(["train", "--local", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "kind must be one of" in capsys.readouterr().err


def test_the_mappo_preset_trains_and_another_preset_cannot_resume_its_folder(tmp_path, capsys):
    out = tmp_path / "mappo"
    args = ["train", "--local", "--n-battles", "16", "--episodes", "24", "--out", str(out)]
    assert main([*args, "--preset", "mappo-vs-greedy", "--quiet"]) == 0
    assert "24 episodes" in capsys.readouterr().out
    saved = json.loads((out / "config.json").read_text())
    assert saved["red"]["kind"] == "mappo" and saved["blue"]["name"] == "greedy"
    assert saved["scenario"]["action_mode"] == "heading"
    rows = (out / "metrics.csv").read_text()
    ckpts = sorted(p.name for p in (out / "checkpoints").iterdir())
    # Another preset's run into this folder: refused before any training, nothing touched.
    code = main([*args, "--preset", "mappo-vs-tactical", "--resume", "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "another run configuration" in err and "blue" in err
    assert (out / "metrics.csv").read_text() == rows
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ckpts
