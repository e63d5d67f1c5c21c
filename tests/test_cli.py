"""The ``swarm`` command line (services.cli): help, replay, battle and bad input.

Most tests plug in a stand-in ``envs.scripted`` (same API: ``LADDER``, ``make_policy``) so they
check the CLI alone; ``test_real_ladder`` runs the real scripted policies when they import.
"""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from envs.config import ScenarioConfig
from envs.replay import record_battle
from services.cli import battle as cli_battle
from services.cli import registry as cli
from tests.test_replay import chase, circle, jittery

pytestmark = pytest.mark.in_process

LADDER = ("random", "greedy", "tactical")


def _random(state, cfg, team, rng):
    n = cfg.n_red if team == "red" else cfg.n_blue
    return rng.uniform(-1.0, 1.0, (state.n_battles, n, 3))


@pytest.fixture
def scripted(monkeypatch: pytest.MonkeyPatch) -> types.ModuleType:
    """A stand-in envs.scripted: random, chase ("greedy") and jittery chase ("tactical")."""
    fake = types.ModuleType("envs.scripted")
    rungs = {"random": _random, "greedy": chase, "tactical": jittery}
    fake.LADDER = LADDER

    def make_policy(name: str, strength: float = 1.0):
        if not 0.0 <= strength <= 1.0:
            raise ValueError(f"strength must be between 0 and 1, got {strength!r}")
        return rungs[name]

    fake.make_policy = make_policy
    monkeypatch.setitem(sys.modules, "envs.scripted", fake)
    return fake


SMALL = ["--n-red", "2", "--n-blue", "3", "--max-steps", "40"]


def _replay_args(tmp_path, *extra: str) -> list[str]:
    return ["replay", "--red", "greedy", "--blue", "tactical", "--out", str(tmp_path), *extra]


# --------------------------------------------------------------------------------------------
# Help


def test_help_lists_the_commands(capsys) -> None:
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "replay" in out and "battle" in out and "usage: swarm" in out


@pytest.mark.parametrize("name", ["replay", "battle"])
def test_subcommand_help(name: str, capsys, scripted) -> None:
    assert cli.main([name, "--help"]) == 0
    out = capsys.readouterr().out
    for flag in ("--red", "--blue", "--red-strength", "--seed", "--n-red", "--n-blue"):
        assert flag in out
    assert "random, greedy, tactical" in out
    assert "between 1 and 64" in out


def test_help_works_without_scripted(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "envs.scripted", None)  # import raises ImportError
    assert cli.main(["replay", "--help"]) == 0
    assert "envs.scripted.LADDER" in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys) -> None:
    assert cli.main([]) == 2
    assert "replay" in capsys.readouterr().err


def test_commands_are_a_registry() -> None:
    assert {"replay", "battle"} <= set(cli.COMMANDS)
    for name, cmd in cli.COMMANDS.items():
        assert cmd.name == name and cmd.help and callable(cmd.run)


# --------------------------------------------------------------------------------------------
# swarm replay


def test_replay_writes_the_files(tmp_path, capsys, scripted) -> None:
    assert cli.main(_replay_args(tmp_path, "--seed", "5", "--size", "96", *SMALL)) == 0
    out = capsys.readouterr().out
    acmi, gif = tmp_path / "battle-5.acmi", tmp_path / "battle-5.gif"
    config = tmp_path / "battle-5.config.json"
    for path in (acmi, gif, config):
        assert path.is_file() and path.stat().st_size > 0
        assert str(path) in out
    assert acmi.read_text(encoding="utf-8").startswith("FileType=text/acmi/tacview\n")
    from PIL import Image

    cfg = ScenarioConfig.model_validate_json(config.read_text(encoding="utf-8"))
    assert (cfg.n_red, cfg.n_blue, cfg.max_steps) == (2, 3, 40)
    rec = record_battle(cfg, chase, jittery, 5)
    with Image.open(gif) as im:
        assert im.size == (96, 96) and im.n_frames == rec.steps + 1
    s = rec.summary()
    result = "draw" if s["winner"] is None else f"{s['winner']} wins"
    assert f"result: {result}" in out
    assert f"survivors: red {s['survivors']['red']}/2, blue {s['survivors']['blue']}/3" in out
    assert f"kills: red {s['kills']['red']}, blue {s['kills']['blue']}" in out


def test_replay_defaults_to_the_replays_dir(tmp_path, monkeypatch, capsys, scripted) -> None:
    monkeypatch.chdir(tmp_path)
    args = ["replay", "--red", "random", "--blue", "greedy", "--format", "acmi", *SMALL]
    assert cli.main(args) == 0
    assert sorted(p.name for p in (tmp_path / "replays").iterdir()) == [
        "battle-0.acmi",
        "battle-0.config.json",
    ]


def test_replay_config_file_reproduces_the_battle(tmp_path, capsys, scripted) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    base = ["--seed", "2", "--format", "acmi"]
    assert cli.main(_replay_args(first, *base, *SMALL)) == 0
    config = first / "battle-2.config.json"
    assert cli.main(_replay_args(second, *base, "--config", str(config))) == 0
    a, b = first / "battle-2.acmi", second / "battle-2.acmi"
    assert a.read_bytes() == b.read_bytes()
    assert config.read_text() == (second / "battle-2.config.json").read_text()


def test_replay_json_summary(tmp_path, capsys, scripted) -> None:
    assert cli.main(_replay_args(tmp_path, "--json", "--format", "acmi", *SMALL)) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["red"] == {"policy": "greedy", "strength": 1.0}
    # Under the survivors rule the side with more UAVs left wins, wiped out or not.
    lead = int(np.sign(s["survivors"]["red"] - s["survivors"]["blue"]))
    names = {1: "win", 0: "draw", -1: "loss"}
    assert s["outcome"] == {"red": names[lead], "blue": names[-lead]}
    assert s["files"] == [str(tmp_path / "battle-0.acmi"), str(tmp_path / "battle-0.config.json")]


# --------------------------------------------------------------------------------------------
# Bad input: exit code 2, the option and the allowed values named, no traceback


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--red", "bogus"], ["--red", "random, greedy, tactical", "bogus"]),
        (["--blue", "ace"], ["--blue", "random, greedy, tactical"]),
        (["--n-red", "0"], ["--n-red", "n_red", "between 1 and 64", "got 0"]),
        (["--n-blue", "65"], ["--n-blue", "n_blue", "between 1 and 64", "got 65"]),
        (["--n-red", "two"], ["--n-red", "invalid int value"]),
        (["--red-strength", "1.5"], ["--red-strength", "between 0 and 1"]),
        (["--blue-strength", "nan"], ["--blue-strength", "between 0 and 1"]),
        (["--seed", "-1"], ["--seed", "between 0 and"]),
        (["--seed", "x"], ["--seed", "must be an integer"]),
        (["--max-steps", "0"], ["--max-steps", "between 1 and 100000"]),
        (["--format", "mp4"], ["--format", "acmi, gif"]),
        (["--format", ""], ["--format", "acmi, gif"]),
        (["--size", "10"], ["--size", "between 64 and 2048"]),
        (["--config", "/no/such/file.json"], ["--config", "cannot read"]),
    ],
)
def test_replay_bad_input(extra, named, tmp_path, capsys, scripted) -> None:
    args = ["replay", "--red", "greedy", "--blue", "random", "--out", str(tmp_path / "o")]
    args = args + extra  # later flags win, so the bad value replaces the good one
    assert cli.main(args) == 2
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert "usage: swarm replay" in captured.err
    for text in named:
        assert text in captured.err, (text, captured.err)
    assert not (tmp_path / "o").exists(), "nothing is written on bad input"


def test_bad_config_file_contents(tmp_path, capsys, scripted) -> None:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"n_red": 3, "v_min": 50.0}))
    assert cli.main(["battle", "--red", "greedy", "--blue", "random", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"--config {path}" in err and "v_min must be at most v_max" in err
    path.write_text("{not json")
    assert cli.main(["battle", "--red", "greedy", "--blue", "random", "--config", str(path)]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    path.write_text(json.dumps({"n_red": 3, "warp_drive": True}))
    assert cli.main(["battle", "--red", "greedy", "--blue", "random", "--config", str(path)]) == 2
    assert "warp_drive" in capsys.readouterr().err


def test_missing_scripted_module_fails_cleanly(monkeypatch, tmp_path, capsys) -> None:
    monkeypatch.setitem(sys.modules, "envs.scripted", None)
    assert cli.main(_replay_args(tmp_path)) == 1
    err = capsys.readouterr().err
    assert "envs.scripted" in err and "Traceback" not in err


# --------------------------------------------------------------------------------------------
# swarm battle


def _battle(capsys, *extra: str) -> dict:
    args = ["battle", "--red", "greedy", "--blue", "tactical", "--json", *extra]
    assert cli.main(args) == 0
    return json.loads(capsys.readouterr().out)


def test_battle_counts_add_up(capsys, scripted) -> None:
    out = _battle(capsys, "--episodes", "12", "--seed", "4", *SMALL)
    assert out["episodes"] == 12 and out["team_size"] == {"red": 2, "blue": 3}
    red, blue = out["red"], out["blue"]
    assert red["wins"] + red["draws"] + red["losses"] == 12
    assert (red["wins"], red["draws"], red["losses"]) == (
        blue["losses"],
        blue["draws"],
        blue["wins"],
    )
    assert 0 < out["mean_steps"] <= 40


def test_battle_is_deterministic(capsys, scripted) -> None:
    a = _battle(capsys, "--episodes", "6", "--seed", "9", *SMALL)
    b = _battle(capsys, "--episodes", "6", "--seed", "9", *SMALL)
    assert a == b


def test_battle_table(capsys, scripted) -> None:
    args = ["battle", "--red", "random", "--blue", "greedy", "--episodes", "5", *SMALL]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "5 battles: red random (strength 1) vs blue greedy (strength 1), 2 vs 3" in out
    assert "wins" in out and "draws" in out and "losses" in out
    assert out.count("\nred ") == 1 and out.count("\nblue ") == 1


def test_battle_zero_episodes_is_bad_input(capsys, scripted) -> None:
    assert cli.main(["battle", "--red", "greedy", "--blue", "greedy", "--episodes", "0"]) == 2
    assert "--episodes" in capsys.readouterr().err


def test_play_battles_agrees_with_record_battle() -> None:
    """Battle b of a batch is the battle record_battle flies for the same key; with
    deterministic policies, battle 0 of seed s is the replay of seed s."""
    cfg = ScenarioConfig(n_red=3, n_blue=3, max_steps=60)
    res = cli_battle.play_battles(cfg, chase, circle, seed=11, episodes=5)
    rec = record_battle(cfg, chase, circle, 11)
    assert tuple(res["outcome"][0]) == rec.outcome
    assert res["length"][0] == rec.steps
    n = cfg.n_red
    assert tuple(res["survivors"][0]) == (rec.alive[-1, :n].sum(), rec.alive[-1, n:].sum())
    assert np.all(res["length"] >= 1) and np.all(res["length"] <= 60)


# --------------------------------------------------------------------------------------------
# The real ladder


def test_real_ladder(tmp_path, capsys) -> None:
    from envs import scripted

    assert tuple(scripted.LADDER) == LADDER
    args = ["replay", "--red", "tactical", "--blue", "greedy", "--seed", "7"]
    args += ["--red-strength", "0.8", "--out", str(tmp_path), "--size", "64", *SMALL]
    assert cli.main(args) == 0
    assert (tmp_path / "battle-7.acmi").is_file() and (tmp_path / "battle-7.gif").is_file()
    assert "result: " in capsys.readouterr().out
    out = _battle(capsys, "--episodes", "4", "--seed", "1", *SMALL)
    assert out["red"]["wins"] + out["red"]["draws"] + out["red"]["losses"] == 4


def test_logging_is_configured_once_from_flags_or_the_environment(monkeypatch, capsys) -> None:
    import logging

    from services import logs

    battle = ["battle", "--red", "greedy", "--blue", "greedy", "--episodes", "1"]
    try:
        assert cli.main(["--log-format", "json", "--log-level", "debug", *battle]) == 0
        capsys.readouterr()
        root = logging.getLogger()
        mine = [h for h in root.handlers if getattr(h, "_swarm", False)]
        assert len(mine) == 1 and root.level == logging.DEBUG
        logging.getLogger("services.control.manager").info(
            "run %s: hi", "r1", extra=logs.run_extra("r1")
        )
        line = json.loads(capsys.readouterr().err.strip().splitlines()[-1])
        assert line["run_id"] == "r1" and line["message"] == "run r1: hi"
        assert line["level"] == "info" and line["logger"] == "services.control.manager"

        monkeypatch.setenv("SWARM_LOG_FORMAT", "text")
        monkeypatch.setenv("SWARM_LOG_LEVEL", "warning")
        assert cli.main(battle) == 0  # configured again: still one handler, now text
        capsys.readouterr()
        assert len([h for h in root.handlers if getattr(h, "_swarm", False)]) == 1
        logging.getLogger("services.x").info("hidden")
        logging.getLogger("services.x").warning("shown")
        err = capsys.readouterr().err
        assert "hidden" not in err and "WARNING services.x: shown" in err

        monkeypatch.setenv("SWARM_LOG_LEVEL", "loud")
        assert cli.main(battle) == 2
        err = capsys.readouterr().err
        assert "SWARM_LOG_LEVEL" in err and "debug" in err and "error" in err
        assert cli.main(["--log-level", "loud", *battle]) == 2
        assert "--log-level" in capsys.readouterr().err
    finally:
        logs.configure(logs.LogSettings(level="warning"))
