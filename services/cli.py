"""The ``swarm`` command line.

    swarm replay --red tactical --blue greedy --seed 7          # replays/battle-7.{acmi,gif}
    swarm battle --red tactical --blue random --episodes 200    # win/draw/loss table

Subcommands are registered in :data:`COMMANDS` by the :func:`command` decorator: each is one
small function that adds its options to an argparse parser and one that runs it and returns an
exit code.  Adding ``train``, ``serve`` or ``submit`` later is one more such pair.

Exit codes: 0 on success, 1 when the work itself failed (a file could not be written, a module
is missing), 2 on bad input.  Bad input is reported as one ``argument --flag: ...`` line after
the subcommand's usage, naming the option and the allowed values, never as a traceback.

The scripted opponents come from ``envs.scripted`` (``LADDER``, ``make_policy``), imported
only when a subcommand needs them.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from pydantic import ValidationError

from envs.config import ScenarioConfig
from envs.validation import range_text

PROG = "swarm"
FORMATS = ("acmi", "gif")
MAX_EPISODES = 10_000
MAX_SEED = 2**32 - 1


class UsageError(Exception):
    """Bad input to a subcommand: reported as ``argument <option>: <message>``, exit code 2."""

    def __init__(self, option: str, message: str) -> None:
        super().__init__(f"{option}: {message}")
        self.option = option
        self.message = message


@dataclass(frozen=True)
class Command:
    """A subcommand: its name, one-line help, and the functions that configure and run it."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    description: str | None = None


COMMANDS: dict[str, Command] = {}


def command(
    name: str, *, help: str, add_arguments: Callable[[argparse.ArgumentParser], None]
) -> Callable[[Callable[[argparse.Namespace], int]], Callable[[argparse.Namespace], int]]:
    """Register ``run(args) -> exit code`` as subcommand ``name``; its docstring describes it."""

    def register(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
        if name in COMMANDS:
            raise ValueError(f"subcommand {name!r} is already registered")
        doc = inspect.cleandoc(run.__doc__) if run.__doc__ else None
        COMMANDS[name] = Command(name, help, add_arguments, run, doc)
        return run

    return register


# --------------------------------------------------------------------------------------------
# Argument types (argparse reports their errors as "argument --flag: ...", exit code 2)


def _int_between(lo: int, hi: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be between {lo} and {hi}, got {value}")
        return value

    return parse


def _float_between(lo: float, hi: float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not (math.isfinite(value) and lo <= value <= hi):
            raise argparse.ArgumentTypeError(f"must be between {lo:g} and {hi:g}, got {text}")
        return value

    return parse


def _formats(text: str) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(p.strip().lower() for p in text.split(",") if p.strip()))
    bad = [n for n in names if n not in FORMATS]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"must be a comma-separated list of {', '.join(FORMATS)}, got {text!r}"
        )
    return names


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


def _error_text(error: Any) -> str:
    msg = str(error["msg"]).removeprefix("Value error, ")
    loc = ".".join(str(x) for x in error["loc"])
    return msg if not loc or msg.startswith(loc) else f"{loc}: {msg}"


def load_json_object(path: Path, option: str, what: str) -> dict[str, Any]:
    """A JSON object from ``path``; unreadable or malformed files are ``option``'s error."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(option, f"cannot read {path}: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(option, f"{path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise UsageError(option, f"{path} must hold a JSON object of {what}")
    return data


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


# --------------------------------------------------------------------------------------------
# Entry point


def build_parser() -> argparse.ArgumentParser:
    # Importing the command modules registers their subcommands (submit, runs, status, watch,
    # ..., serve, train).
    from services import cli_client, cli_serve, cli_train  # noqa: F401

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="UAV swarm confrontation: scripted battles, replays and training.",
        epilog=f"Run '{PROG} <command> --help' for a command's options.",
    )
    parser.add_argument(
        "--log-level",
        choices=("debug", "info", "warning", "error"),
        help="what to log to stderr (default: SWARM_LOG_LEVEL, else info)",
    )
    parser.add_argument(
        "--log-format",
        choices=("text", "json"),
        help="log lines as text or one JSON object each (default: SWARM_LOG_FORMAT, else text)",
    )
    subs = parser.add_subparsers(dest="command", metavar="<command>", title="commands")
    for cmd in COMMANDS.values():
        sub = subs.add_parser(
            cmd.name,
            help=cmd.help,
            description=cmd.description,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        cmd.add_arguments(sub)
        sub.set_defaults(_run=cmd.run, _parser=sub)
    return parser


def _configure_logging(args: argparse.Namespace) -> None:
    """Logging from the flags, else ``SWARM_LOG_*`` (a bad environment value: exit 2)."""
    from pydantic import ValidationError

    from services.logs import LogSettings, configure

    given = {
        k: v for k, v in (("level", args.log_level), ("format", args.log_format)) if v is not None
    }
    try:
        settings = LogSettings(**given)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        raise UsageError(f"SWARM_LOG_{str(err['loc'][0]).upper()}", _error_text(err)) from None
    configure(settings)


def _exit_code(exc: SystemExit) -> int:
    if exc.code is None:
        return 0
    return exc.code if isinstance(exc.code, int) else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``swarm`` command line; returns the exit code (0 ok, 1 failure, 2 bad input)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error argparse already printed (2)
        return _exit_code(exc)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    sub: argparse.ArgumentParser = args._parser
    try:
        _configure_logging(args)
        return int(args._run(args))
    except UsageError as exc:
        sub.print_usage(sys.stderr)
        print(f"{sub.prog}: error: argument {exc.option}: {exc.message}", file=sys.stderr)
        return 2
    except ImportError as exc:
        print(f"{sub.prog}: error: a required module is missing: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"{sub.prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{sub.prog}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # ``python -m services.cli``: run the imported module's main, where subcommands register.
    from services.cli import main as _main

    sys.exit(_main())
