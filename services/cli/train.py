"""``swarm train``: a whole training run with a progress bar and live win rates.

    swarm train --preset paper-maddpg                     # Ray: embedded local, or RAY_ADDRESS
    swarm train --preset masac-vs-maddpg --workers 3 --out runs/try
    swarm train --local --preset paper-maddpg --episodes 200 --out runs/try   # no Ray
    swarm train --config run.json --resume --out runs/try

The run folder gets ``config.json`` (the fully resolved RunConfig), ``metrics.csv`` (one row
per episode), ``checkpoints/``, the reward and win-rate figures, and with Ray also
``throughput.csv`` and ``summary.json``.  ``--resume`` continues from the latest checkpoint.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from services.cli.registry import UsageError, _error_text, _int_between, command, load_json_object


def _train_arguments(p: argparse.ArgumentParser) -> None:
    from agents.run_config import PRESETS

    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--preset", choices=sorted(PRESETS), help="a named run configuration")
    what.add_argument("--config", type=Path, metavar="FILE", help="a RunConfig JSON file")
    p.add_argument(
        "--local",
        action="store_true",
        help="train in this process without Ray (default: the distributed trainer on Ray)",
    )
    p.add_argument(
        "--workers",
        type=_int_between(1, 1024),
        metavar="N",
        help="override the number of Ray rollout workers",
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
        values = load_json_object(args.config, "--config", "RunConfig fields")
    for flag, field in (("episodes", "episodes"), ("n_battles", "n_battles"), ("seed", "seed")):
        if getattr(args, flag) is not None:
            values[field] = getattr(args, flag)
    if getattr(args, "workers", None) is not None:
        values.setdefault("distributed", {})["workers"] = args.workers
    try:
        return RunConfig.model_validate(values)
    except ValidationError as exc:
        text = "; ".join(_error_text(e) for e in exc.errors(include_url=False))
        raise UsageError("--config" if args.config else "--preset", text) from None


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
    from agents import checkpoint, run_folder

    run = _run_config(args)
    out = args.out if args.out is not None else Path("runs") / run.name
    latest = run_folder.latest(out)
    if args.resume and latest is None:
        raise UsageError("--resume", f"{out} holds no checkpoint to resume from")
    if not args.resume and out.exists() and any(out.iterdir()):
        raise UsageError("--out", f"{out} already holds a run; pass --resume or another --out")
    if not args.local:
        return _train_distributed(run, out, latest if args.resume else None, quiet=args.quiet)
    from agents.trainer import LocalTrainer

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


def _train_distributed(run: Any, out: Path, resume_from: Path | None, *, quiet: bool) -> int:
    """The Ray pipeline: workers, replay, learners, this process as the coordinator."""
    from agents import checkpoint
    from services.runtime.coordinator import RunCoordinator

    coordinator = RunCoordinator(run, out)
    if resume_from is not None:
        try:
            coordinator.restore(checkpoint.load(resume_from))
        except ValueError as exc:
            raise UsageError("--resume", str(exc)) from None
        print(f"resumed from {resume_from} at episode {coordinator.log.episodes}")
    try:
        coordinator.start()
    except ValueError as exc:
        raise UsageError("--workers", str(exc)) from None
    result = _train_with_progress(coordinator, quiet=quiet, initial=coordinator.log.episodes)
    rates = result.win_rates
    lag = result.policy_lag
    print(
        f"{result.episodes} episodes, {result.env_steps} steps in {result.wall_s:.0f} s; "
        f"last {run.metrics_window}: red wins {rates['red']:.0%}, blue wins {rates['blue']:.0%}, "
        f"draws {rates['draw']:.0%}; policy lag p50 {lag['p50']:g} p95 {lag['p95']:g} versions"
    )
    for team, spi in result.samples_per_insert.items():
        print(f"{team}: samples per insert {spi['held']:.3f} (target {spi['target']:.3f})")
    for event in result.events:
        print(f"event: {event}")
    if result.stopped_reason:
        print(f"stopped early: {result.stopped_reason}")
        return 1
    print(f"wrote {out}/config.json, metrics.csv, throughput.csv, checkpoints/ and the figures")
    return 0


def _train_with_progress(trainer: Any, *, quiet: bool, initial: int | None = None) -> Any:
    """Run a LocalTrainer or a RunCoordinator under a progress bar of live win rates."""
    from tqdm import tqdm

    bar = tqdm(
        total=trainer.log.limit,
        initial=trainer.log.episodes if initial is None else initial,
        disable=quiet,
        unit="ep",
        dynamic_ncols=True,
    )

    def on_episode(t: Any) -> None:
        """Advance the progress bar and show the latest win rates and returns."""
        bar.update(t.log.episodes - bar.n)
        last = t.log.history[-1]
        bar.set_postfix_str(
            f"red {last.red_win_rate:.0%} blue {last.blue_win_rate:.0%} "
            f"draw {last.draw_rate:.0%} | R red {last.red_return:+.1f} "
            f"blue {last.blue_return:+.1f}"
        )

    try:
        if hasattr(trainer, "train"):
            return trainer.train(on_episode=on_episode)
        trainer.on_episode = on_episode
        return trainer.run()
    finally:
        bar.close()
