"""MAPPO against the scripted ladder: train, evaluate on held-out battles, draw time to strength.

    python docs/scripts/onpolicy.py train --preset mappo-vs-greedy --seeds 0 1 2
    python docs/scripts/onpolicy.py evaluate runs/onpolicy/mappo-vs-greedy-s0 --battles 1000
    python docs/scripts/onpolicy.py curve runs/onpolicy/mappo-vs-greedy-s* runs/vs-greedy/...
    python docs/scripts/onpolicy.py select runs/onpolicy/mappo-vs-tactical-s2 --rung tactical
    python docs/scripts/onpolicy.py noise RUN... --episodes 60000 120000 --jsonl F
    python docs/scripts/onpolicy.py shots runs/onpolicy/league-mappo-teacher-s0 --rung tactical
    python docs/scripts/onpolicy.py steps --seed 0 --steps 1000000 2000000 --red max_log_std=0
    python docs/scripts/onpolicy.py exploit runs/onpolicy/league-mappo-capped-s0 --episodes 30000
    python docs/scripts/onpolicy.py metagame random greedy tactical runs/onpolicy/RUN...
    python docs/scripts/onpolicy.py table        # the evaluations in markdown, bars checked
    python docs/scripts/onpolicy.py figure --out docs/figures/time-to-strength.png

``train`` runs a preset through the Ray pipeline, exactly as ``swarm train --preset`` does
(one run per seed, ``runs/onpolicy/<preset>-s<seed>``; ``--local`` for the single-process
trainer).  ``evaluate`` plays a run's final red team, with greedy actions, against each
scripted rung on ``--battles`` held-out battles per side (both sides, the mirror for blue;
evaluation seeds from 9000 on, which no training run uses), and the rung against itself on
the same battles as the baseline; one JSON line per pairing goes to
``docs/figures/onpolicy-evaluation.jsonl``, which ``table`` prints with the issue's bars.
``curve`` evaluates every checkpoint of the given runs against greedy (fewer battles, one
seed) with the wall-clock time the run had trained when it wrote it (``wall_s`` in the
checkpoint), and greedy itself on the same battles; ``figure`` draws those curves, one
colour per algorithm, one line per training seed.  ``select`` picks a run's checkpoint by
validation: its last ``--last`` checkpoints against a rung on validation battles (evaluation
seeds 9100-9101, both sides, apart from the held-out seeds), one JSON line each, and the best
by wins minus losses last; ``evaluate`` that checkpoint for a held-out figure.  ``noise``
plays the checkpoints nearest the given episodes on the same validation battles and records
the turn and thrust Gaussians' stds (how wide the policy's exploration had grown).
``shots`` counts the missiles of each run's final team as red against a rung on validation
battles (seed 9100), and of the rung against itself on the same battles: fired, hit, how
many the shooter fired while jammed (its hit chance times ``jam_hit_factor``), from the
target's tail zone (``p_hit_tail``) and beyond the missile's reach.  ``steps``
trains the MAPPO learning test's run (``tests/test_learning_onpolicy.py``: 5 vs 5 against
greedy, the presets' MLP recipe with ``--red`` fields, 256 battles, one thread, in process)
for one seed and plays it with greedy actions on the test's 800 battles each time it passes
one of ``--steps``, beside greedy against itself: the rows the test's bar was set from
(``docs/figures/mappo-learning-steps.jsonl``).  ``exploit`` trains a fresh MAPPO best
response against each run's final red team for the same budget (``agents.best_response``)
and records its held-out result against the team beside the team against itself
(``docs/figures/exploitability.jsonl``).  ``metagame`` plays every pair of the given rungs
and teams on held-out battles and solves the payoff table's Nash equilibrium
(``docs/figures/metagame.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from agents import checkpoint, run_folder  # noqa: E402
from agents.evaluate import LearnerPolicy, evaluate  # noqa: E402
from agents.run_config import RunConfig, preset  # noqa: E402
from agents.teams import load_frozen, team_spec  # noqa: E402
from envs.policy import Policy  # noqa: E402
from envs.scripted import make_policy  # noqa: E402

FIGURES = ROOT / "docs" / "figures"
EVAL_SEED = 9000  # held out: training runs draw their battles from the run seed's streams
RUNGS = ("random", "greedy", "tactical")


def train(
    preset_name: str,
    seed: int,
    out: Path,
    *,
    local: bool,
    episodes: int | None,
    minutes: float | None = None,
    red: dict[str, Any] | None = None,
    blue: dict[str, Any] | None = None,
    tag: str = "",
    fields: dict[str, Any] | None = None,
) -> Path:
    """One run of the preset (``red`` overrides fields of its red team's config, ``blue``
    fields of its blue team, e.g. a scripted curriculum, ``fields`` the run's own, e.g.
    ``n_battles``); with ``minutes`` it is stopped at that wall-clock time (its last
    checkpoint is then)."""
    import threading
    import time

    values = preset(preset_name).model_dump(mode="json")
    values["seed"] = seed
    values["name"] = f"{preset_name}{tag}-s{seed}"
    if episodes is not None:
        values["episodes"] = episodes
    values.update(fields or {})
    if red:
        values["red"]["config"].update(red)
    if blue:
        values["blue"].update(blue)
    run = RunConfig.model_validate(values)
    folder = out / run.name
    deadline = None if minutes is None else time.monotonic() + 60.0 * minutes
    if local:
        from agents.trainer import LocalTrainer

        trainer = LocalTrainer(run, folder)

        def on_episode(t: LocalTrainer) -> None:
            if deadline is not None and time.monotonic() > deadline:
                t.book.stop(f"time limit of {minutes} min")

        result = trainer.train(on_episode=on_episode)
    else:
        from services.runtime.coordinator import RunCoordinator

        coordinator = RunCoordinator(run, folder)
        if deadline is not None:

            def watch() -> None:
                while not coordinator.finished:
                    if time.monotonic() > deadline:
                        coordinator.stop(f"time limit of {minutes} min")
                        return
                    time.sleep(1.0)

            threading.Thread(target=watch, daemon=True).start()
        result = coordinator.run()
    print(
        f"{run.name}: {result.episodes} episodes, {result.env_steps} steps in "
        f"{result.wall_s:.0f} s; last {run.metrics_window}: {result.win_rates}",
        flush=True,
    )
    return folder


def checkpoints(run_dir: Path) -> list[Path]:
    return list(run_folder.by_episode(run_dir).values())


def team_policy(
    path: Path, team: str = "red", scenario: dict[str, Any] | None = None
) -> tuple[LearnerPolicy, RunConfig, dict[str, Any]]:
    """The checkpoint's ``team`` as a greedy policy, and its run; ``scenario`` overrides
    fields of the run's scenario (another team size: a set-encoder team only, agents.teams)."""
    from agents.run_config import FrozenTeam

    payload = checkpoint.load(path)
    run = RunConfig.model_validate_json(payload["run_config"])
    if scenario:
        battle = run.scenario.model_validate({**run.scenario.model_dump(), **scenario})
        run = run.model_copy(update={"scenario": battle})
    learner = load_frozen(
        FrozenTeam(checkpoint=str(path), team=team),  # type: ignore[arg-type]
        team_spec(run.scenario, team),
        device="cpu",
    )
    meta = {
        "episode": int(payload["episodes"]),
        "env_steps": int(payload["env_steps"]),
        "wall_s": float(payload.get("wall_s", float("nan"))),
    }
    return LearnerPolicy(learner), run, meta


def evaluate_run(
    run_dir: Path,
    battles: int,
    seeds: int,
    rungs: tuple[str, ...],
    scenario: dict[str, Any] | None = None,
) -> Iterator[dict]:
    """The run's final red team against each rung on held-out battles, both sides
    (``run_dir`` may also name one checkpoint of a run), in the run's scenario with the
    fields ``scenario`` overrides."""
    path = run_dir if run_dir.is_file() else checkpoints(run_dir)[-1]
    policy, run, meta = team_policy(path, scenario=scenario)
    eval_seeds = tuple(range(EVAL_SEED, EVAL_SEED + seeds))
    per_seed = max(1, battles // seeds)
    for rung in rungs:
        ev = evaluate(policy, make_policy(rung), run.scenario, per_seed, eval_seeds)
        base = evaluate(make_policy(rung), make_policy(rung), run.scenario, per_seed, eval_seeds)
        yield {
            "run": run.name,
            "checkpoint": path.name,
            "algorithm": run.red.kind,
            "opponent": rung,
            "seed": run.seed,
            "eval_seeds": list(eval_seeds),
            **({"scenario": scenario} if scenario else {}),
            **meta,
            "result": ev.as_dict(),
            "rung_against_itself": base.as_dict(),
        }


def curve_points(run_dir: Path, battles: int) -> Iterator[dict]:
    """Every checkpoint's red team against greedy, with the run's training time then, and
    greedy itself on the same battles (the baseline)."""
    seeds = (EVAL_SEED + 100,)
    baseline: float | None = None
    for path in checkpoints(run_dir):
        policy, run, meta = team_policy(path)
        greedy = make_policy("greedy")
        if baseline is None:
            baseline = evaluate(greedy, greedy, run.scenario, battles, seeds).total.win_rate
        total = evaluate(policy, greedy, run.scenario, battles, seeds).total
        yield {
            "run": run.name,
            "algorithm": run.red.kind,
            "network": getattr(run.red.config, "network", "mlp"),  # type: ignore[union-attr]
            "max_log_std": getattr(run.red.config, "max_log_std", None),  # type: ignore[union-attr]
            "seed": run.seed,
            **meta,
            "battles": total.episodes,
            "win_rate": total.win_rate,
            "loss_rate": total.losses / max(total.episodes, 1),
            "greedy_self_win_rate": baseline,
        }


VALIDATION_SEEDS = (EVAL_SEED + 100, EVAL_SEED + 101)  # apart from the held-out ones


def validation_row(path: Path, rung: str, battles: int) -> dict:
    """One checkpoint against ``rung`` on validation battles (``battles`` per side over
    seeds 9100-9101), with an on-policy team's turn and thrust Gaussians' stds then."""
    policy, run, meta = team_policy(path)
    seeds = VALIDATION_SEEDS
    total = evaluate(policy, make_policy(rung), run.scenario, battles // 2, seeds).total
    n = total.episodes
    log_std = getattr(getattr(policy.learner, "actor", None), "log_std", None)
    return {
        "run": run.name,
        "checkpoint": path.name,
        "opponent": rung,
        "seed": run.seed,
        "validation_seeds": list(seeds),
        **meta,
        "wins": total.wins,
        "draws": total.draws,
        "losses": total.losses,
        "battles": n,
        "margin": (total.wins - total.losses) / max(n, 1),
        **({} if log_std is None else {"std": log_std.detach().exp().tolist()}),
    }


def shot_counts(red: Any, blue: Any, scenario: Any, battles: int, seed: int) -> dict:
    """Each side's missiles over ``battles`` greedy battles (``red`` plays red): fired, hit,
    how many of those the shooter fired while jammed (its hit chance then times
    ``jam_hit_factor``), while jammed by its target's own jammer (``jammed_by_target``: the
    target's jammer on and the shooter inside its bubble), at a target with no missile left
    (``at_unarmed``: it can never have a shot that keeps the tactical rung from jamming), at a
    target *committed* on an ally of the shooter (``at_committed``, ``committed_jammed``,
    ``committed_jammed_by_target``, ``committed_hit``: ``committed_targets``), from
    the target's vulnerable tail zone (``p_hit_tail``), and at a target beyond the missile's
    reach (a jammed fire control's mistake, a sure miss); with the battles' W/D/L for red and
    their mean length."""
    import numpy as np

    from envs import combat, core
    from envs.geometry import pairwise
    from envs.policy import joint_actions

    ac = core.tables(scenario).ac
    rng = np.random.default_rng(seed)
    state = core.reset(scenario, np.random.default_rng([seed, 1]), battles)
    sides = {"red": slice(0, scenario.n_red), "blue": slice(scenario.n_red, None)}
    kinds: tuple[str, ...] = ("fired", "hit", "fired_jammed", "hit_jammed", "fired_tail")
    kinds += ("hit_tail", "beyond")
    kinds += ("jammed_by_target", "at_unarmed", "at_committed", "committed_jammed")
    kinds += ("committed_jammed_by_target", "committed_hit")
    counts = {side: dict.fromkeys(kinds, 0) for side in sides}
    outcome, length = np.zeros(battles, np.int64), np.zeros(battles, np.int64)
    done = np.zeros(battles, bool)
    pick = (np.arange(battles)[:, None], np.arange(scenario.n_agents)[None, :])
    jam_reach = np.broadcast_to(np.asarray(ac.jam_range, dtype=float), (scenario.n_agents,))
    for _ in range(scenario.max_steps):
        actions = joint_actions(state, scenario, red, blue, rng)
        unarmed = state.missiles == 0  # before this step's shots
        committed = committed_targets(state, ac, scenario.n_red)  # as the moves were chosen
        state, res = core.step(state, actions, scenario, autoreset=False)
        jammed = state.jammed > 0  # the flag this step's shots were resolved with
        # The shots were resolved on the geometry after the move, which the state now holds.
        pw = pairwise(state.pos, state.heading)
        on_target = (*pick, res.target)
        # The target's tail zone, its own range and cone (the j axis), as core.step's.
        zone = combat.in_vulnerable_zone(pw.dist, pw.cos_de, ac.vulnerable_range, ac.cos_vulnerable)
        tail = zone[on_target]
        beyond = pw.dist[on_target] > np.asarray(ac.attack_range)  # the shooter's reach
        by_target = state.jam_on[pick[0], res.target] & (
            pw.dist[on_target] <= jam_reach[res.target]
        )
        at_unarmed = unarmed[pick[0], res.target]
        # Committed on an ally of the shooter: on some ally other than the shooter itself.
        on_shooter = committed[on_target[0], res.target, on_target[1]]
        at_committed = committed.sum(axis=2)[pick[0], res.target] > on_shooter
        for side, cols in sides.items():
            fired, hit = res.fired[:, cols], res.hit[:, cols]
            c = counts[side]
            for kind, where in (("", res.fired), ("_jammed", jammed), ("_tail", tail)):
                c[f"fired{kind}"] += int((fired & where[:, cols]).sum())
                c[f"hit{kind}"] += int((hit & where[:, cols]).sum())
            c["beyond"] += int((fired & beyond[:, cols]).sum())
            c["jammed_by_target"] += int((fired & jammed[:, cols] & by_target[:, cols]).sum())
            c["at_unarmed"] += int((fired & at_unarmed[:, cols]).sum())
            held = fired & at_committed[:, cols]
            c["at_committed"] += int(held.sum())
            c["committed_jammed"] += int((held & jammed[:, cols]).sum())
            c["committed_jammed_by_target"] += int(
                (held & jammed[:, cols] & by_target[:, cols]).sum()
            )
            c["committed_hit"] += int((held & hit).sum())
        new = res.done & ~done
        outcome[new], length[new] = res.outcome[new, 0], res.length[new]
        done |= res.done
        if done.all():
            break
    wdl = [int((outcome == o).sum()) for o in (1, 0, -1)]
    rates = {f"{side}_rates": shot_rates(c) for side, c in counts.items()}
    return {**counts, **rates, "red_wdl": wdl, "mean_length": float(length.mean())}


def committed_targets(state: Any, ac: Any, n_red: int) -> Any:
    """(B, A, A) bool: UAV j is *committed* on enemy k (``envs.combat.committed_on``, on the
    true geometry), k's nose counted off j beyond the tactical rung's ``jam_angle``: a
    tactical UAV so placed has a clean shot, so it neither jams nor turns away, whoever else
    points at it (``envs.scripted._assess``): the shot a bait's ally can take at it unjammed
    by the target itself."""
    import numpy as np

    from envs.aircraft import rows
    from envs.combat import committed_on
    from envs.geometry import pairwise
    from envs.scripted import TACTICS

    pw = pairwise(state.pos, state.heading)
    red = np.arange(state.alive.shape[1]) < n_red
    return committed_on(
        pw.dist,
        pw.cos_ac,
        state.alive & (state.missiles > 0),
        state.alive,
        red[:, None] != red[None, :],
        rows(ac.attack_range),
        rows(ac.cos_attack),
        math.cos(math.radians(TACTICS.jam_angle)),
    )


def shot_rates(side: dict[str, int]) -> dict[str, float]:
    """A side's hit rate per missile, the shares it fired while jammed, from a tail, beyond
    reach, at an unarmed target and at a committed one, the share of its jammed shots that
    its target's own jammer jammed (of all, and of those at committed targets), the share of
    its committed shots that were jammed, and the hit rates of its jammed, unjammed, tail and
    committed shots (nan where it fired none of a kind)."""

    def ratio(a: int, b: int) -> float:
        return a / b if b else float("nan")

    clear_fired, clear_hit = side["fired"] - side["fired_jammed"], side["hit"] - side["hit_jammed"]
    return {
        "hit_rate": ratio(side["hit"], side["fired"]),
        "jammed_share": ratio(side["fired_jammed"], side["fired"]),
        "hit_rate_jammed": ratio(side["hit_jammed"], side["fired_jammed"]),
        "hit_rate_unjammed": ratio(clear_hit, clear_fired),
        "tail_share": ratio(side["fired_tail"], side["fired"]),
        "hit_rate_tail": ratio(side["hit_tail"], side["fired_tail"]),
        "beyond_share": ratio(side["beyond"], side["fired"]),
        "by_target_share": ratio(side["jammed_by_target"], side["fired_jammed"]),
        "at_unarmed_share": ratio(side["at_unarmed"], side["fired"]),
        "committed_share": ratio(side["at_committed"], side["fired"]),
        "committed_jammed_share": ratio(side["committed_jammed"], side["at_committed"]),
        "committed_by_target_share": ratio(
            side["committed_jammed_by_target"], side["committed_jammed"]
        ),
        "hit_rate_committed": ratio(side["committed_hit"], side["at_committed"]),
    }


def shots_row(path: Path, rung: str, battles: int) -> dict:
    """The checkpoint's red team against ``rung`` on validation battles (seed 9100), its
    missiles and the rung's, beside the rung against itself on the same battles."""
    policy, run, meta = team_policy(path)
    seed = VALIDATION_SEEDS[0]
    rows = {
        name: shot_counts(red, make_policy(rung), run.scenario, battles, seed)
        for name, red in (("team", policy), ("rung_against_itself", make_policy(rung)))
    }
    return {
        "run": run.name,
        "checkpoint": path.name,
        "opponent": rung,
        "seed": seed,
        **meta,
        **rows,
    }


def validation_points(run_dir: Path, rung: str, battles: int, last: int) -> Iterator[dict]:
    """The run's last ``last`` checkpoints against ``rung`` on validation battles, then the
    best by wins minus losses, with the rung against itself on the same battles beside it."""
    rows = []
    paths = checkpoints(run_dir)[-last:]
    for path in paths:
        rows.append(validation_row(path, rung, battles))
        yield rows[-1]
    best = max(rows, key=lambda r: r["margin"])
    scenario = team_policy(paths[-1])[1].scenario
    itself = evaluate(
        make_policy(rung), make_policy(rung), scenario, battles // 2, VALIDATION_SEEDS
    )
    baseline = {k: getattr(itself.total, k) for k in ("wins", "draws", "losses", "episodes")}
    yield {
        "best": str(run_dir / "checkpoints" / best["checkpoint"]),
        **best,
        "rung_against_itself": baseline,
    }


def nearest_checkpoints(run_dir: Path, episodes: list[int]) -> list[Path]:
    """The run's checkpoint nearest each of ``episodes``."""
    kept = run_folder.by_episode(run_dir)
    return [kept[min(kept, key=lambda e: abs(e - want))] for want in episodes]


def recipe_label(point: dict) -> str:
    """A curve's legend entry: the algorithm, and for MAPPO its recipe (the presets' MLP with
    its noise capped, or the set encoder and the uncapped MLP measured before it)."""
    if point["algorithm"] != "mappo":
        return str(point["algorithm"])
    if point.get("network") == "slots":
        return "mappo (set encoder)"
    capped = point.get("max_log_std") is not None
    return "mappo (mlp, capped: the presets)" if capped else "mappo (mlp, uncapped)"


def figure(points: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {
        "mappo (mlp, capped: the presets)": "tab:red",
        "mappo (set encoder)": "tab:purple",
        "mappo (mlp, uncapped)": "tab:pink",
        "maddpg": "tab:blue",
        "masac": "tab:green",
        "ippo": "tab:orange",
    }

    fig, ax = plt.subplots(figsize=(10, 4.5))
    runs: dict[str, list[dict]] = {}
    for p in points:  # one line per run and training seed
        runs.setdefault(f"{p['run']}-s{p['seed']}", []).append(p)
    labelled: set[str] = set()
    for _run, pts in sorted(runs.items()):
        pts.sort(key=lambda p: p["wall_s"])
        algo = recipe_label(pts[0])
        ax.plot(
            [p["wall_s"] / 60 for p in pts],
            [100 * p["win_rate"] for p in pts],
            color=colours.get(algo, "grey"),
            marker=".",
            alpha=0.8,
            label=None if algo in labelled else algo,
        )
        labelled.add(algo)
    ax.axhline(60, color="black", ls=":", lw=1, label="target: 60% wins")
    base = [p["greedy_self_win_rate"] for p in points if "greedy_self_win_rate" in p]
    if base:
        ax.axhline(
            100 * sum(base) / len(base), color="grey", ls="--", lw=1, label="greedy against itself"
        )
    ax.set_xlabel("wall-clock training time (min)")
    ax.set_ylabel("win rate against greedy (%)")
    battles = points[0]["battles"] if points else 0
    ax.set_title(
        f"Time to strength: 5 vs 5 against greedy, greedy actions, {battles} battles both sides"
    )
    ax.set_ylim(0, 100)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: the curves fill the axes
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


BARS = ("mappo", "league")  # issue 7's bars per rung; issue 18's 70% wins against every rung
LEAGUE_BAR = 0.70


def meets_target(opponent: str, total: dict[str, Any], bar: str = "mappo") -> bool | None:
    """Whether an evaluation's totals meet the issue's bar for the rung.  ``mappo`` (issue 7):
    greedy at least 60% wins and at most 20% losses, tactical wins at least 10 points above
    losses, None for a rung without one; ``league`` (issue 18): at least 70% wins against
    every rung."""
    if bar not in BARS:
        raise ValueError(f"bar must be one of {BARS}, got {bar!r}")
    wins, losses = total["wins"] / total["episodes"], total["losses"] / total["episodes"]
    if bar == "league":
        return wins >= LEAGUE_BAR
    if opponent == "greedy":
        return wins >= 0.60 and losses <= 0.20
    if opponent == "tactical":
        return wins - losses >= 0.10
    return None


def table(rows: list[dict], bar: str = "mappo") -> str:
    """A markdown table of the evaluations, the newest row per run, seed, checkpoint and rung,
    each checked against ``bar`` (``meets_target``)."""
    latest: dict[tuple, dict] = {}
    for row in rows:
        latest[(row["run"], row["seed"], row["checkpoint"], row["opponent"])] = row
    lines = [
        "| run | seed | steps | wall | rung | W/D/L | wins (95% CI) | losses (95% CI) "
        "| rung vs itself W/D/L | bar met |",
        "|---|---:|---:|---:|---|---|---|---|---|---|",
    ]
    for (run, seed, _ckpt, rung), row in sorted(latest.items()):
        t, base = row["result"]["total"], row["rung_against_itself"]["total"]
        n = t["episodes"]
        w_lo, w_hi = t["win_rate_ci95"]
        l_lo, l_hi = t["loss_rate_ci95"]
        met = meets_target(rung, t, bar)
        lines.append(
            f"| {run} | {seed} | {row['env_steps'] / 1e6:.1f}M | {row['wall_s'] / 60:.1f} min "
            f"| {rung} | {t['wins']}/{t['draws']}/{t['losses']} of {n} "
            f"| {100 * t['wins'] / n:.1f}% ({100 * w_lo:.1f}-{100 * w_hi:.1f}) "
            f"| {100 * t['losses'] / n:.1f}% ({100 * l_lo:.1f}-{100 * l_hi:.1f}) "
            f"| {base['wins']}/{base['draws']}/{base['losses']} "
            f"| {'-' if met is None else ('yes' if met else 'no')} |"
        )
    return "\n".join(lines)


def exploit_row(
    run_dir: Path, episodes: int, snapshots: int, battles: int, seeds: int, n_battles: int = 256
) -> dict:
    """Approximate exploitability of a run's final red team (``agents.best_response``): a
    fresh MAPPO team with the presets' recipe (its learning rate annealed over the budget)
    trains ``episodes`` against it, the team playing blue; the best of ``snapshots`` stages
    on the validation battles (seeds 9100-9101) then plays it greedily on the held-out
    battles (``battles`` per side over ``seeds`` evaluation seeds from 9000), beside the
    team against itself on the same battles."""
    import torch

    from agents.best_response import best_response
    from agents.run_config import FrozenTeam, MAPPOTeam

    torch.set_num_threads(1)
    path = run_dir if run_dir.is_file() else checkpoints(run_dir)[-1]
    run = RunConfig.model_validate_json(checkpoint.load(path)["run_config"])
    recipe = preset("mappo-vs-greedy").red
    assert isinstance(recipe, MAPPOTeam)
    steps = episodes * run.scenario.max_steps  # at most: the anneal ends by the budget's end
    learner = recipe.model_copy(
        update={"config": recipe.config.model_copy(update={"lr_anneal_steps": steps})}
    )
    eval_seeds = tuple(range(EVAL_SEED, EVAL_SEED + seeds))
    result = best_response(
        FrozenTeam(checkpoint=str(path), team="red"),  # type: ignore[arg-type]
        learner,
        run.scenario,
        episodes,
        n_battles=n_battles,
        seed=0,
        eval_episodes=max(1, battles // seeds),
        eval_seeds=eval_seeds,
        snapshots=snapshots,
        select_seeds=(9100, 9101),
    )
    return {"run": run.name, "checkpoint": path.name, "algorithm": run.red.kind, **result.as_dict()}


def metagame(policies: list[str], battles: int, seeds: int, first_only: bool = False) -> dict:
    """Every pair of ``policies`` (scripted rungs by name, run folders for their final red
    team, or checkpoints; ``:blue`` after either takes its blue team) on held-out battles,
    ``battles`` per side over ``seeds`` evaluation seeds from 9000, greedy actions; the payoff
    table (row's win rate minus loss rate) and its Nash equilibrium
    (``agents.metagame.solve_zero_sum``: the game is symmetric, so one mixture).  With
    ``first_only`` only the first policy plays, against each of the others (its pairings,
    the rest of the table empty and no equilibrium)."""
    from agents.crossplay import PayoffTable, play_pair
    from agents.metagame import solve_zero_sum

    acting: list[Policy] = []
    names: list[str] = []
    scenario = None
    for spec in policies:
        if spec in RUNGS:
            acting.append(make_policy(spec))
            names.append(spec)
            continue
        where, side = spec.rsplit(":", 1) if spec.endswith((":red", ":blue")) else (spec, "red")
        path = Path(where)
        path = path if path.is_file() else checkpoints(path)[-1]
        policy, run, meta = team_policy(path, side)
        acting.append(policy)
        names.append(f"{run.name}@{meta['episode']}" + ("" if side == "red" else ":blue"))
        if scenario is not None and run.scenario != scenario:  # every pair plays one battle
            raise SystemExit(f"{spec}: its run's scenario differs from the first team's")
        scenario = scenario or run.scenario
    cfg = scenario if scenario is not None else preset("mappo-vs-greedy").scenario
    eval_seeds = tuple(range(EVAL_SEED, EVAL_SEED + seeds))
    per_seed = max(1, battles // seeds)
    pairs = {
        (i, j): play_pair(acting[i], acting[j], cfg, per_seed, eval_seeds)
        for i in range(1 if first_only else len(acting))
        for j in range(i + 1, len(acting))
    }
    table = PayoffTable.from_pairs(names, pairs)
    game = {"eval_seeds": list(eval_seeds), "battles_per_side": per_seed * seeds}
    if first_only:
        return {**game, **table.as_dict(), "nash": None, "value": None}
    nash, _, value = solve_zero_sum(table.payoff_matrix())
    return {**game, **table.as_dict(), "nash": [float(w) for w in nash], "value": value}


def _value(text: str) -> Any:
    """A flag value as JSON where it parses (numbers, lists, true/false), else a string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _append(path: Path, rows: Iterator[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")
            f.flush()
            print(json.dumps(row), flush=True)


def league_table(run_dir: Path) -> str:
    """The pool of a league run at its last checkpoint: each member's share of the battles
    that would come next, its battles and red's results and live score against it, then the
    members that left."""
    from agents.league import League

    ckpt = run_folder.latest(run_dir)
    if ckpt is None:
        raise SystemExit(f"{run_dir} holds no checkpoint")
    payload = checkpoint.load(ckpt)
    run = RunConfig.model_validate_json(payload["run_config"])
    if run.league is None:
        raise SystemExit(f"{run_dir}: its blue team is not a league")
    league = League(run.league)
    league.load_state_dict(payload["league"])
    lines = [
        f"{run.name} at episode {payload['episodes']} ({ckpt.name}):",
        "",
        "| member | weight | battles | red W / D / L | red's live score |",
        "|---|---:|---:|---|---:|",
    ]
    for r in league.table():
        lines.append(
            f"| `{r['id']}` | {r['weight']:.3f} | {r['games']} | {r['wins']} / {r['draws']} / "
            f"{r['losses']} | {r['score']:.3f} |"
        )
    for m in league.departed.values():
        lines.append(
            f"| `{m.id}` (left) | | {m.games} | {m.wins} / {m.draws} / {m.losses} | {m.score:.3f} |"
        )
    return "\n".join(lines)


def learning_steps(
    seed: int, steps: list[int], red: dict[str, Any], battles: int = 200
) -> list[dict]:
    """The MAPPO learning test's run for ``seed`` with ``red``'s recipe fields, one row each
    time it passes one of ``steps`` environment steps: greedy actions on the test's battles
    (``battles`` per evaluation seed and side; the test plays 200)."""
    import time

    import torch

    from agents.trainer import LocalTrainer
    from tests.test_learning_onpolicy import EVAL_SEEDS, SCENARIO, learning_run

    torch.set_num_threads(1)
    run, scenario = learning_run(seed, red), SCENARIO
    itself = evaluate(make_policy("greedy"), make_policy("greedy"), scenario, battles, EVAL_SEEDS)
    marks, rows, start = sorted(steps), [], time.perf_counter()

    def at_marks(trainer: LocalTrainer) -> None:
        while marks and trainer.env_steps >= marks[0]:
            marks.pop(0)
            learner = trainer.teams["red"].learner
            assert learner is not None
            policy = LearnerPolicy(learner)
            total = evaluate(policy, make_policy("greedy"), scenario, battles, EVAL_SEEDS).total
            rows.append(
                {
                    "seed": seed,
                    "red": red,
                    "env_steps": trainer.env_steps,
                    "wall_s": round(time.perf_counter() - start, 1),
                    "total": total.as_dict(),
                    "greedy_itself": itself.total.as_dict(),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
        if not marks:
            trainer.book.stop("the last of --steps")

    LocalTrainer(run).train(on_episode=at_marks)
    return rows


def _steps(args: argparse.Namespace) -> None:
    red = {k: _value(v) for k, v in (item.split("=", 1) for item in args.red)}
    _append(args.jsonl, iter(learning_steps(args.seed, args.steps, red)))


def _exploit(args: argparse.Namespace) -> None:
    for run_dir in args.runs:
        row = exploit_row(
            run_dir, args.episodes, args.snapshots, args.battles, args.seeds, args.n_battles
        )
        _append(args.jsonl, iter([row]))


def _metagame(args: argparse.Namespace) -> None:
    game = metagame(args.policies, args.battles, args.seeds, args.first_only)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(game, indent=1) + "\n")
    if args.first_only:  # its pairings: W/D/L with the wins' and the losses' intervals
        for name, r in zip(game["names"][1:], game["results"][0][1:], strict=True):
            (w_lo, w_hi), (l_lo, l_hi) = r["win_rate_ci95"], r["loss_rate_ci95"]
            print(
                f"{name:<40} {r['wins']}/{r['draws']}/{r['losses']} of {r['episodes']}  wins "
                f"{100 * r['win_rate']:.1f}% ({100 * w_lo:.1f}-{100 * w_hi:.1f})  losses "
                f"{100 * r['loss_rate']:.1f}% ({100 * l_lo:.1f}-{100 * l_hi:.1f})",
                flush=True,
            )
        return
    for name, weight, row in zip(game["names"], game["nash"], game["payoff"], strict=True):
        cells = " ".join(f"{x:+.2f}" for x in row)
        print(f"{weight:6.3f}  {name:<40} {cells}", flush=True)
    print(f"value {game['value']:+.4f}", flush=True)


def _noise(args: argparse.Namespace) -> None:
    for run_dir in args.runs:
        paths = nearest_checkpoints(run_dir, args.episodes)
        _append(args.jsonl, (validation_row(p, args.rung, args.battles) for p in paths))


def _emit(rows: Iterator[dict], jsonl: Path | None) -> None:
    """Append the rows to ``jsonl``, or print them as JSON lines where it is None."""
    if jsonl is not None:
        _append(jsonl, rows)
        return
    for row in rows:
        print(json.dumps(row), flush=True)


def _select(args: argparse.Namespace) -> None:
    _emit(validation_points(args.run, args.rung, args.battles, args.last), args.jsonl)


def _shots(args: argparse.Namespace) -> None:
    rows = (shots_row(checkpoints(r)[-1], args.rung, args.battles) for r in args.runs)
    _emit(rows, args.jsonl)


HANDLERS = {
    "noise": _noise,
    "steps": _steps,
    "exploit": _exploit,
    "metagame": _metagame,
    "select": _select,
    "shots": _shots,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    t = sub.add_parser("train", help="train a preset for each seed")
    t.add_argument("--preset", required=True)
    t.add_argument("--seeds", type=int, nargs="+", default=[0])
    t.add_argument("--out", type=Path, default=ROOT / "runs" / "onpolicy")
    t.add_argument("--local", action="store_true", help="single-process trainer, no Ray")
    t.add_argument("--episodes", type=int, default=None, help="override the preset's budget")
    t.add_argument("--minutes", type=float, default=None, help="stop at this wall-clock time")
    t.add_argument(
        "--red",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a field of the red team's config (JSON values; repeatable)",
    )
    t.add_argument(
        "--blue",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a field of the blue team (e.g. strength_start=0.3; repeatable)",
    )
    t.add_argument("--tag", default="", help="added to the run name before the seed")
    t.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a field of the run (e.g. n_battles=64, checkpoint_every=1000)",
    )
    e = sub.add_parser("evaluate", help="final teams against the rungs, held-out battles")
    e.add_argument(
        "runs", type=Path, nargs="+", help="run folders (their last checkpoint) or checkpoints"
    )
    e.add_argument("--battles", type=int, default=1000, help="battles per side and rung")
    e.add_argument("--seeds", type=int, default=5, help="evaluation seeds the battles span")
    e.add_argument("--rungs", nargs="+", default=list(RUNGS), choices=RUNGS)
    e.add_argument("--jsonl", type=Path, default=FIGURES / "onpolicy-evaluation.jsonl")
    e.add_argument(
        "--scenario",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="play another battle than the run's (e.g. n_red=20 n_blue=20 obs_k=8; JSON values)",
    )
    c = sub.add_parser("curve", help="every checkpoint against greedy, with its wall time")
    c.add_argument("runs", type=Path, nargs="+")
    c.add_argument("--battles", type=int, default=200, help="battles per side")
    c.add_argument("--jsonl", type=Path, default=FIGURES / "time-to-strength.jsonl")
    sel = sub.add_parser("select", help="a run's checkpoint best on validation battles")
    sel.add_argument("run", type=Path, help="the run folder")
    sel.add_argument("--rung", default="tactical", choices=RUNGS)
    sel.add_argument("--battles", type=int, default=400, help="validation battles per side")
    sel.add_argument("--last", type=int, default=6, help="how many of the last checkpoints")
    sel.add_argument("--jsonl", type=Path, default=None, help="also append the rows here")
    ns = sub.add_parser(
        "noise", help="checkpoints near given episodes on validation battles, with their stds"
    )
    ns.add_argument("runs", type=Path, nargs="+", help="run folders")
    ns.add_argument("--episodes", type=int, nargs="+", required=True)
    ns.add_argument("--rung", default="tactical", choices=RUNGS)
    ns.add_argument("--battles", type=int, default=400, help="validation battles per side")
    ns.add_argument("--jsonl", type=Path, required=True, help="append the rows here")
    sh = sub.add_parser("shots", help="a run's final team's missiles and the rung's, as red")
    sh.add_argument("runs", type=Path, nargs="+", help="run folders (their last checkpoint)")
    sh.add_argument("--rung", default="tactical", choices=RUNGS)
    sh.add_argument("--battles", type=int, default=500, help="validation battles, red side")
    sh.add_argument("--jsonl", type=Path, default=None, help="also append the rows here")
    st = sub.add_parser("steps", help="the MAPPO learning test's run, evaluated at given steps")
    st.add_argument("--seed", type=int, default=0)
    st.add_argument("--steps", type=int, nargs="+", required=True)
    st.add_argument(
        "--red",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a field of the red team's MAPPO config over the presets' recipe (repeatable)",
    )
    st.add_argument("--jsonl", type=Path, default=FIGURES / "mappo-learning-steps.jsonl")
    tb = sub.add_parser("table", help="the evaluations as a markdown table, with the bars")
    tb.add_argument(
        "--jsonl",
        type=Path,
        nargs="+",
        default=[FIGURES / "onpolicy-evaluation.jsonl"],
        help="evaluation rows, one file or several (read in order)",
    )
    tb.add_argument(
        "--bar",
        choices=BARS,
        default="mappo",
        help="mappo: issue 7's bar per rung; league: issue 18's 70%% wins against every rung",
    )
    ex = sub.add_parser("exploit", help="a fresh MAPPO best response against a run's team")
    ex.add_argument("runs", type=Path, nargs="+", help="run folders (their last checkpoint)")
    ex.add_argument("--episodes", type=int, default=30000, help="the best response's budget")
    ex.add_argument("--snapshots", type=int, default=3, help="stages picked from on validation")
    ex.add_argument("--battles", type=int, default=1000, help="held-out battles per side")
    ex.add_argument("--seeds", type=int, default=5, help="evaluation seeds the battles span")
    ex.add_argument("--n-battles", type=int, default=256, help="battles the best response trains")
    ex.add_argument("--jsonl", type=Path, default=FIGURES / "exploitability.jsonl")
    mg = sub.add_parser("metagame", help="every pair of policies, the payoffs and their Nash")
    mg.add_argument(
        "policies", nargs="+", help="rung names, run folders or checkpoints (:blue: its blue team)"
    )
    mg.add_argument("--battles", type=int, default=500, help="held-out battles per side")
    mg.add_argument("--seeds", type=int, default=5, help="evaluation seeds the battles span")
    mg.add_argument("--json", type=Path, default=FIGURES / "metagame.json")
    mg.add_argument(
        "--first-only",
        action="store_true",
        help="only the first policy's pairings with each of the others (no equilibrium)",
    )
    lg = sub.add_parser("league", help="a league run's pool at its last checkpoint, as a table")
    lg.add_argument("run", type=Path, help="the run folder")
    f = sub.add_parser("figure", help="draw the time-to-strength curves")
    f.add_argument("--jsonl", type=Path, default=FIGURES / "time-to-strength.jsonl")
    f.add_argument("--out", type=Path, default=FIGURES / "time-to-strength.png")
    args = ap.parse_args(argv)
    if args.what == "train":
        red = {k: _value(v) for k, v in (item.split("=", 1) for item in args.red)}
        blue = {k: _value(v) for k, v in (item.split("=", 1) for item in args.blue)}
        fields = {k: _value(v) for k, v in (item.split("=", 1) for item in args.set)}
        for seed in args.seeds:
            train(
                args.preset,
                seed,
                args.out,
                local=args.local,
                episodes=args.episodes,
                minutes=args.minutes,
                red=red,
                blue=blue,
                tag=args.tag,
                fields=fields,
            )
    elif args.what == "evaluate":
        battle = {k: _value(v) for k, v in (item.split("=", 1) for item in args.scenario)}
        for run_dir in args.runs:
            rows = evaluate_run(run_dir, args.battles, args.seeds, tuple(args.rungs), battle)
            _append(args.jsonl, rows)
    elif args.what == "curve":
        for run_dir in args.runs:
            _append(args.jsonl, curve_points(run_dir, args.battles))
    elif args.what in HANDLERS:
        HANDLERS[args.what](args)
    elif args.what == "league":
        print(league_table(args.run))
    elif args.what == "table":
        files = args.jsonl
        table_rows = [
            json.loads(line) for f in files for line in f.read_text().splitlines() if line
        ]
        print(table(table_rows, args.bar))
    else:
        points = [json.loads(line) for line in args.jsonl.read_text().splitlines() if line]
        print(figure(points, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
