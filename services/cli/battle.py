"""``swarm replay`` and ``swarm battle``: scripted teams (or a saved run's) in battle.

    swarm replay --red tactical --blue greedy --seed 7          # replays/battle-7.{acmi,gif}
    swarm battle --red tactical --blue random --episodes 200    # win/draw/loss table

The scripted opponents come from ``envs.scripted`` (``LADDER``, ``make_policy``), imported
only when a subcommand needs them.
"""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from pydantic import ValidationError

from envs.config import ScenarioConfig
from envs.validation import range_text
from services.cli.registry import (
    FORMATS,
    MAX_EPISODES,
    MAX_SEED,
    UsageError,
    _error_text,
    _float_between,
    _formats,
    _int_between,
    command,
    load_json_object,
)

# --------------------------------------------------------------------------------------------
# Shared pieces: scripted policies and the scenario


def _scripted() -> ModuleType:
    """``envs.scripted``, imported on first use (the CLI must start without it)."""
    return importlib.import_module("envs.scripted")


def _ladder_text() -> str:
    try:
        return ", ".join(_scripted().LADDER)
    except Exception:  # noqa: BLE001 - help must print even while envs.scripted is broken
        return "a rung of envs.scripted.LADDER"


def _add_team_options(p: argparse.ArgumentParser) -> None:
    ladder = _ladder_text()
    teams = p.add_argument_group("teams")
    teams.add_argument(
        "--red", required=True, metavar="RUNG", help=f"scripted policy of red: {ladder}"
    )
    teams.add_argument(
        "--blue", required=True, metavar="RUNG", help=f"scripted policy of blue: {ladder}"
    )
    for team in ("red", "blue"):
        teams.add_argument(
            f"--{team}-strength",
            type=_float_between(0.0, 1.0),
            default=1.0,
            metavar="F",
            help=f"strength of the {team} policy, between 0 and 1 (default: 1)",
        )
    scen = p.add_argument_group("scenario")
    scen.add_argument(
        "--seed",
        type=_int_between(0, MAX_SEED),
        default=0,
        metavar="N",
        help="random seed: fixes spawns, hit rolls and policy noise (default: 0)",
    )
    for flag, field, metavar, what in (
        ("--n-red", "n_red", "N", "red UAVs"),
        ("--n-blue", "n_blue", "M", "blue UAVs"),
        ("--max-steps", "max_steps", "T", "step limit of a battle"),
    ):
        info = ScenarioConfig.model_fields[field]
        scen.add_argument(
            flag,
            type=int,
            metavar=metavar,
            help=f"{what}, {range_text(info.metadata)} (default: {info.default})",
        )
    scen.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="scenario JSON (ScenarioConfig fields, e.g. a written *.config.json); "
        "--n-red, --n-blue and --max-steps override it",
    )


_FLAG_FIELDS = {"n_red": "--n-red", "n_blue": "--n-blue", "max_steps": "--max-steps"}


def _scenario(args: argparse.Namespace) -> ScenarioConfig:
    """The resolved scenario: defaults, then ``--config``, then the explicit flags."""
    values: dict[str, Any] = {}
    if args.config is not None:
        values = _load_config(args.config)
    flags = {f: getattr(args, f) for f in _FLAG_FIELDS if getattr(args, f) is not None}
    values.update(flags)
    try:
        return ScenarioConfig.model_validate(values)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        first = errors[0]["loc"][0] if errors[0]["loc"] else None
        if first in flags:
            option = _FLAG_FIELDS[str(first)]
        elif args.config is not None:
            option = f"--config {args.config}"
        else:
            option = "scenario"
        raise UsageError(option, "; ".join(_error_text(e) for e in errors)) from None


def _load_config(path: Path) -> dict[str, Any]:
    return load_json_object(path, "--config", "ScenarioConfig fields")


def _policies(args: argparse.Namespace) -> tuple[Any, Any]:
    """The red and blue scripted policies named by ``--red`` / ``--blue``."""
    scripted = _scripted()
    ladder = tuple(scripted.LADDER)
    out = []
    for team in ("red", "blue"):
        name = getattr(args, team)
        if name not in ladder:
            raise UsageError(f"--{team}", f"must be one of {', '.join(ladder)}, got {name!r}")
        strength = getattr(args, f"{team}_strength")
        try:
            out.append(scripted.make_policy(name, strength=strength))
        except ValueError as exc:
            raise UsageError(f"--{team}-strength", str(exc)) from None
    return out[0], out[1]


def _matchup(args: argparse.Namespace, cfg: ScenarioConfig) -> str:
    return (
        f"red {args.red} (strength {args.red_strength:g}) vs "
        f"blue {args.blue} (strength {args.blue_strength:g}), "
        f"{cfg.n_red} vs {cfg.n_blue}, seed {args.seed}"
    )


# --------------------------------------------------------------------------------------------
# swarm replay


def _replay_arguments(p: argparse.ArgumentParser) -> None:
    _add_team_options(p)
    out = p.add_argument_group("output")
    out.add_argument(
        "--out",
        type=Path,
        default=Path("replays"),
        metavar="DIR",
        help="directory for the files, created if missing (default: replays)",
    )
    out.add_argument(
        "--format",
        type=_formats,
        default=FORMATS,
        metavar="LIST",
        help="comma-separated files to write: acmi (Tacview), gif (default: acmi,gif); "
        "the scenario JSON is always written",
    )
    out.add_argument(
        "--fps",
        type=_float_between(0.5, 50.0),
        default=10.0,
        metavar="F",
        help="GIF frames per second, between 0.5 and 50 (default: 10)",
    )
    out.add_argument(
        "--size",
        type=_int_between(64, 2048),
        default=512,
        metavar="PX",
        help="GIF side in pixels, between 64 and 2048 (default: 512)",
    )
    out.add_argument("--json", action="store_true", help="print the summary as JSON")


@command(
    "replay",
    help="record one scripted battle as Tacview ACMI and GIF",
    add_arguments=_replay_arguments,
)
def replay(args: argparse.Namespace) -> int:
    """Fly one battle between two scripted policies and write its replay.

    Writes DIR/battle-<seed>.acmi (open it in Tacview), DIR/battle-<seed>.gif and
    DIR/battle-<seed>.config.json (the fully resolved scenario, loadable with --config),
    then prints who won, the survivors, the kills and the file paths.
    """
    from envs import replay as rp

    cfg = _scenario(args)
    red, blue = _policies(args)
    rec = rp.record_battle(cfg, red, blue, seed=args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"battle-{args.seed}"
    written = []
    config_path = stem.with_name(stem.name + ".config.json")
    config_path.write_text(rec.cfg.model_dump_json(indent=2) + "\n", encoding="utf-8")
    if "acmi" in args.format:
        written.append(rp.write_acmi(rec, stem.with_suffix(".acmi"), title=_matchup(args, cfg)))
    if "gif" in args.format:
        written.append(rp.write_gif(rec, stem.with_suffix(".gif"), fps=args.fps, size=args.size))
    written.append(config_path)
    summary = rec.summary()
    if args.json:
        summary = {
            **summary,
            "red": {"policy": args.red, "strength": args.red_strength},
            "blue": {"policy": args.blue, "strength": args.blue_strength},
            "files": [str(p) for p in written],
        }
        print(json.dumps(summary, indent=2))
        return 0
    print(_replay_text(args, rec.cfg, summary, written))
    return 0


def _ended_text(s: dict[str, Any]) -> str:
    if s["ended_by"] == "elimination":
        wiped = [t for t in ("red", "blue") if s["survivors"][t] == 0]
        return "(" + " and ".join(wiped) + " wiped out)"
    return "(time limit, on survivors)" if s["winner"] else "(time limit)"


def _replay_text(
    args: argparse.Namespace, cfg: ScenarioConfig, s: dict[str, Any], written: list[Path]
) -> str:
    winner = s["winner"]
    result = "draw" if winner is None else f"{winner} wins"
    fired, hit = s["shots_fired"], s["shots_hit"]
    lines = [
        _matchup(args, cfg),
        f"result: {result} {_ended_text(s)} after {s['steps']} steps ({s['duration_s']:g} s)",
        f"survivors: red {s['survivors']['red']}/{cfg.n_red}, "
        f"blue {s['survivors']['blue']}/{cfg.n_blue}",
        f"kills: red {s['kills']['red']}, blue {s['kills']['blue']} "
        f"(missiles fired/hit: red {fired['red']}/{hit['red']}, "
        f"blue {fired['blue']}/{hit['blue']})",
    ]
    crashes = {t: s["losses"][t]["collision"] + s["losses"][t]["boundary"] for t in ("red", "blue")}
    if any(crashes.values()):
        lines.append(
            f"crashes (collision or left the arena): red {crashes['red']}, blue {crashes['blue']}"
        )
    lines += [f"wrote {p}" for p in written]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# swarm battle


def _battle_arguments(p: argparse.ArgumentParser) -> None:
    _add_team_options(p)
    p.add_argument(
        "--episodes",
        type=_int_between(1, MAX_EPISODES),
        default=100,
        metavar="N",
        help=f"battles to play, all at once in one batch, 1 to {MAX_EPISODES} (default: 100)",
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON")


def play_battles(
    cfg: ScenarioConfig, red_policy: Any, blue_policy: Any, seed: int, episodes: int
) -> dict[str, np.ndarray]:
    """Play ``episodes`` battles as one batch (B = episodes) until every one is over.

    Battle b spawns from ``prng.keys_from_seed(seed, episodes)[b]`` (battle 0 is the battle
    ``swarm replay --seed`` records); the policies draw from ``np.random.default_rng(seed)``.
    Returns per battle ``outcome`` (B, 2) (+1 win, 0 draw, -1 loss for red, blue),
    ``length`` (B,) and ``survivors`` (B, 2).
    """
    from envs import core, prng
    from envs.policy import joint_actions

    rng = np.random.default_rng(seed)
    state = core.reset_from_keys(cfg, prng.keys_from_seed(seed, episodes))
    red = core.tables(cfg).red
    live = np.arange(episodes)
    outcome = np.zeros((episodes, 2), dtype=np.int8)
    length = np.zeros(episodes, dtype=np.int32)
    survivors = np.zeros((episodes, 2), dtype=np.int32)
    for _ in range(cfg.max_steps):
        actions = joint_actions(state, cfg, red_policy, blue_policy, rng)
        state, res = core.step(state, actions, cfg, autoreset=False)
        done = res.done
        if done.any():
            idx = live[done]
            outcome[idx] = res.outcome[done]
            length[idx] = res.length[done]
            alive = state.alive[done]
            survivors[idx, 0] = (alive & red).sum(axis=1)
            survivors[idx, 1] = (alive & ~red).sum(axis=1)
            live = live[~done]
            if live.size == 0:
                break
            state = state.take(~done)
    return {"outcome": outcome, "length": length, "survivors": survivors}


@command(
    "battle",
    help="play many scripted battles at once and count wins",
    add_arguments=_battle_arguments,
)
def battle(args: argparse.Namespace) -> int:
    """Play N battles between two scripted policies with the batched core (B = N at once)
    and print each team's wins, draws and losses, the mean battle length and survivors."""
    cfg = _scenario(args)
    red, blue = _policies(args)
    res = play_battles(cfg, red, blue, seed=args.seed, episodes=args.episodes)
    n = args.episodes
    table = {}
    for k, team in enumerate(("red", "blue")):
        o = res["outcome"][:, k]
        table[team] = {
            "wins": int((o > 0).sum()),
            "draws": int((o == 0).sum()),
            "losses": int((o < 0).sum()),
            "mean_survivors": float(res["survivors"][:, k].mean()),
        }
    mean_len = float(res["length"].mean())
    if args.json:
        out = {
            "episodes": n,
            "seed": args.seed,
            "team_size": {"red": cfg.n_red, "blue": cfg.n_blue},
            "red": {"policy": args.red, "strength": args.red_strength, **table["red"]},
            "blue": {"policy": args.blue, "strength": args.blue_strength, **table["blue"]},
            "mean_steps": mean_len,
        }
        print(json.dumps(out, indent=2))
        return 0
    print(f"{n} battles: {_matchup(args, cfg)}")
    print(f"{'':6}{'wins':>6}{'draws':>7}{'losses':>8}{'win rate':>10}{'survivors':>11}")
    for team, row in table.items():
        print(
            f"{team:6}{row['wins']:>6}{row['draws']:>7}{row['losses']:>8}"
            f"{100.0 * row['wins'] / n:>9.1f}%{row['mean_survivors']:>11.2f}"
        )
    print(f"mean length {mean_len:.1f} steps of {cfg.max_steps} ({mean_len * cfg.dt:.1f} s)")
    return 0
