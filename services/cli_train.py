"""``swarm train --local``: a whole training run in this process, with live win rates.

    swarm train --local --preset paper-maddpg --episodes 200 --out runs/try
    swarm train --local --config run.json --resume --out runs/try

The run folder gets ``config.json`` (the fully resolved RunConfig), ``metrics.csv`` (one row
per episode) and ``checkpoints/``.  ``--resume`` continues from the folder's latest checkpoint.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from services.cli import UsageError, _error_text, _int_between, command


def _train_arguments(p: argparse.ArgumentParser) -> None:
    from agents.run_config import PRESETS

    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--preset", choices=sorted(PRESETS), help="a named run configuration")
    what.add_argument("--config", type=Path, metavar="FILE", help="a RunConfig JSON file")
    p.add_argument(
        "--local",
        action="store_true",
        help="train in this process without Ray (the only mode of this version; required)",
    )
    p.add_argument(
        "--episodes",
        type=_int_between(1, 100_000_000),
        metavar="N",
        help="override the number of episodes to train",
    )
    p.add_argument(
        "--n-battles",
        type=_int_between(1, 65_536),
        metavar="B",
        help="override the battles stepped at once",
    )
    p.add_argument("--seed", type=_int_between(0, 2**32 - 1), metavar="N", help="override the seed")
    p.add_argument("--out", type=Path, metavar="DIR", help="run folder (default: runs/<run name>)")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its latest checkpoint"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _run_config(args: argparse.Namespace) -> Any:
    from agents.run_config import RunConfig, preset

    if args.preset is not None:
        values = preset(args.preset).model_dump(mode="json")
    else:
        try:
            values = json.loads(args.config.read_text(encoding="utf-8"))
        except OSError as exc:
            raise UsageError("--config", f"cannot read {args.config}: {exc}") from None
        except json.JSONDecodeError as exc:
            raise UsageError("--config", f"{args.config} is not valid JSON: {exc}") from None
    for flag, field in (("episodes", "episodes"), ("n_battles", "n_battles"), ("seed", "seed")):
        if getattr(args, flag) is not None:
            values[field] = getattr(args, flag)
    try:
        return RunConfig.model_validate(values)
    except ValidationError as exc:
        text = "; ".join(_error_text(e) for e in exc.errors(include_url=False))
        raise UsageError("--config" if args.config else "--preset", text) from None


def _latest_checkpoint(out: Path) -> Path | None:
    ckpts = sorted((out / "checkpoints").glob("ckpt-*.pt"))
    return ckpts[-1] if ckpts else None


@command(
    "train",
    help="train both teams (MADDPG, MASAC, scripted, frozen)",
    add_arguments=_train_arguments,
)
def train(args: argparse.Namespace) -> int:
    """Train a run in this process and print its final win rates.

    The progress bar shows the moving win rates of red and blue, the draw rate and the
    learners' critic losses as the run goes.
    """
    if not args.local:
        raise UsageError("--local", "this version trains in-process only; pass --local")
    from agents import checkpoint
    from agents.trainer import LocalTrainer

    run = _run_config(args)
    out = args.out if args.out is not None else Path("runs") / run.name
    latest = _latest_checkpoint(out)
    if args.resume and latest is None:
        raise UsageError("--resume", f"{out} holds no checkpoint to resume from")
    if not args.resume and out.exists() and any(out.iterdir()):
        raise UsageError("--out", f"{out} already holds a run; pass --resume or another --out")
    trainer = LocalTrainer(run, out)
    if args.resume and latest is not None:
        try:
            trainer.restore(checkpoint.load(latest))
        except ValueError as exc:
            raise UsageError("--resume", str(exc)) from None
        print(f"resumed from {latest} at episode {trainer.episodes}")
    result = _train_with_progress(trainer, quiet=args.quiet)
    rates = result.win_rates
    print(
        f"{result.episodes} episodes, {result.env_steps} steps; last {run.metrics_window}: "
        f"red wins {rates['red']:.0%}, blue wins {rates['blue']:.0%}, draws {rates['draw']:.0%}"
    )
    if result.stopped_reason:
        print(f"stopped early: {result.stopped_reason}")
        return 1
    print(f"wrote {out}/config.json, metrics.csv and checkpoints/")
    return 0


def _train_with_progress(trainer: Any, *, quiet: bool) -> Any:
    from tqdm import tqdm

    bar = tqdm(
        total=trainer.run.episodes,
        initial=trainer.episodes,
        disable=quiet,
        unit="ep",
        dynamic_ncols=True,
    )

    def on_episode(t: Any) -> None:
        bar.update(t.episodes - bar.n)
        last = t.history[-1]
        bar.set_postfix_str(
            f"red {last.red_win_rate:.0%} blue {last.blue_win_rate:.0%} "
            f"draw {last.draw_rate:.0%} | R red {last.red_return:+.1f} "
            f"blue {last.blue_return:+.1f}"
        )

    try:
        return trainer.train(on_episode=on_episode)
    finally:
        bar.close()
