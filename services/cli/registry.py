"""The ``swarm`` command line: the registry of subcommands, shared option types, ``main``.

    swarm replay --red tactical --blue greedy --seed 7          # services/cli/battle.py
    swarm train --preset mappo-vs-greedy                        # services/cli/train.py
    swarm serve                                                 # services/cli/serve.py
    swarm submit --preset paper-maddpg --server URL             # services/cli/client.py

Subcommands are registered in :data:`COMMANDS` by the :func:`command` decorator: each is one
small function that adds its options to an argparse parser and one that runs it and returns an
exit code.  Adding ``train``, ``serve`` or ``submit`` later is one more such pair.

Exit codes: 0 on success, 1 when the work itself failed (a file could not be written, a module
is missing), 2 on bad input.  Bad input is reported as one ``argument --flag: ...`` line after
the subcommand's usage, naming the option and the allowed values, never as a traceback.

"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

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
        """Add the decorated function to :data:`COMMANDS` under the command's name."""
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
        """The integer in ``text``, or an argparse error naming the allowed range."""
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
        """The finite number in ``text``, or an argparse error naming the allowed range."""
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


# --------------------------------------------------------------------------------------------
# Entry point


def build_parser() -> argparse.ArgumentParser:
    """The ``swarm`` parser with every registered subcommand and the logging options."""
    # Importing the command modules registers their subcommands (submit, runs, status, watch,
    # ..., serve, train).
    from services.cli import admin, battle, client, serve, train  # noqa: F401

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
