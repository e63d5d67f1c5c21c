"""Generate ``docs/results.md`` from the reproduction runs: cross-play, ratings, equilibria,
exploitability and what of the paper's claims holds.

    .venv/bin/python docs/scripts/reproduce.py train --episodes 6000 --out runs/repro
    .venv/bin/python docs/scripts/reproduce.py figures --runs runs/repro
    .venv/bin/python docs/scripts/results_report.py --runs runs/repro --episodes 50 --stages 3000

Every number in the report comes from this script's run:

1. **Cross-play.** The final teams of every run (red and blue), grouped by algorithm, the
   teams of the checkpoints at the ``--stages`` episodes (grouped as ``<algorithm>-e<N>``),
   plus the scripted ladder (random, greedy, tactical). Every pair plays ``--episodes``
   battles per seed on each side, with greedy actions, as Ray tasks
   (``services.jobs.crossplay.pair_task``, the service's own code).
2. **Ratings and equilibria.** Plackett-Luce ratings, the all-against-all meta-game
   equilibrium, and the game between every two populations: MASAC against MADDPG, and each
   algorithm's final teams against its own earlier stages (``agents.metagame``).
3. **Exploitability.** A fresh best response (``--br-algorithm``, the learning tests' recipe
   of ``learn_vs_greedy.py``) trains for ``--br-episodes`` episodes against one final MADDPG
   team and one final MASAC team (``agents.best_response``).
4. **Verdicts.** A plain statement for each of the paper's claims, decided from the numbers
   above and their intervals.

Steps 1 and 3 are the slow ones; they store their results under ``RUNS/report/`` with the
inputs they came from (each best response; each pair of the table), and a later call reuses
what is stored while those inputs are unchanged.  So ``--only exploitability`` can run as
soon as the first runs finish, ``--only crossplay`` plays the finished runs' pairs while the
others train, and the report is rebuilt without replaying anything.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from agents import run_folder

ROOT = Path(__file__).resolve().parents[2]
SCRIPTED = ("random", "greedy", "tactical")


def checkpoints(folder: Path) -> dict[int, Path]:
    """The run's checkpoints by the episode they were saved at."""
    return run_folder.by_episode(folder)


def collect_policies(
    runs: Path, stages: tuple[int, ...] = ()
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Cross-play entries (name, group, policy spec, checkpoint path) and the runs found.

    Each run gives its final red and blue team (group: the team's algorithm) and, for every
    episode count in ``stages``, the teams of the checkpoint nearest to it (named by the
    episode it was saved at, grouped as ``<algorithm>-e<stage>``) unless that is the final one.
    """
    entries: list[dict[str, Any]] = []
    found = []
    for folder in sorted(runs.iterdir()):
        summary = folder / run_folder.SUMMARY
        ckpts = checkpoints(folder) if folder.is_dir() else {}
        if not summary.is_file() or not ckpts:
            continue
        cfg = json.loads((folder / run_folder.CONFIG).read_text())
        s = json.loads(summary.read_text())
        found.append(
            {
                "run": folder.name,
                "red": cfg["red"]["kind"],
                "blue": cfg["blue"]["kind"],
                "episodes": s["episodes"],
                "wall_s": s["wall_s"],
                "resumed": any("resumed" in e for e in s.get("events", [])),
                "win_rates": s["win_rates"],
            }
        )
        final = max(ckpts)
        picks = [(final, "", "")]
        for stage in sorted(set(stages)):
            near = min(ckpts, key=lambda e: (abs(e - stage), e))
            if near != final and near not in [p[0] for p in picks]:
                picks.append((near, f"-e{near}", f"-e{stage}"))
        for team in ("red", "blue"):
            for episode, name_suffix, group_suffix in picks:
                entries.append(
                    {
                        "name": f"{folder.name}-{team}{name_suffix}",
                        "group": cfg[team]["kind"] + group_suffix,
                        "policy": {"kind": "checkpoint", "run_id": "r", "team": team},
                        "path": str(ckpts[episode]),
                        "episode": episode,
                        "scenario": cfg["scenario"],
                    }
                )
    for rung in SCRIPTED:
        entries.append(
            {
                "name": rung,
                "group": "scripted",
                "policy": {"kind": "scripted", "name": rung},
                "path": None,
            }
        )
    return entries, found


def file_stamp(path: str | None) -> list[Any] | None:
    """What identifies a checkpoint file's contents for the cache: its absolute path, size
    and mtime (absolute, so ``--runs runs/repro`` and the default find the same entries)."""
    if path is None:
        return None
    st = Path(path).stat()
    return [str(Path(path).resolve()), st.st_size, st.st_mtime_ns]


def cached(path: Path, key: dict[str, Any], compute: Callable[[], Any]) -> Any:
    """``compute()``, or its stored result when ``path`` holds one made from the same ``key``."""
    key = json.loads(json.dumps(key))  # as it reads back: lists, not tuples
    if path.is_file():
        stored = json.loads(path.read_text())
        if stored.get("key") == key:
            print(f"{path}: reused", flush=True)
            return stored["value"]
    value = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key, "value": value}, indent=1, default=float))
    return value


def crossplay(
    entries: list[dict[str, Any]], episodes: int, seeds: list[int], store: Path
) -> dict[str, Any]:
    """The table of every pair of ``entries``; pairs already played with the same policies
    (files unchanged), episodes and seeds are read back from ``store``, the rest are played
    as Ray tasks and added to it."""
    import ray

    from envs.config import ScenarioConfig
    from services.jobs.crossplay import CrossplayCreate, NamedPolicy, launch_pairs, report
    from services.runtime.ray_runtime import ensure_ray

    scenarios = {json.dumps(e["scenario"], sort_keys=True) for e in entries if "scenario" in e}
    if len(scenarios) > 1:
        raise SystemExit("the runs were trained on different scenarios: one report per scenario")
    scenario = ScenarioConfig.model_validate(json.loads(next(iter(scenarios))))
    named = [
        NamedPolicy.model_validate({k: e[k] for k in ("name", "group", "policy")}) for e in entries
    ]
    req = CrossplayCreate(policies=named, episodes=episodes, seeds=seeds, scenario=scenario)
    pairs = [(i, j) for i in range(len(named)) for j in range(i + 1, len(named))]
    ident = [[e["name"], e["group"], file_stamp(e["path"])] for e in entries]
    setting = [episodes, seeds, scenario.model_dump(mode="json")]
    keys = {p: json.dumps([ident[p[0]], ident[p[1]], setting]) for p in pairs}
    stored = json.loads(store.read_text()) if store.is_file() else {"pairs": {}, "walls": []}
    missing = [p for p in pairs if keys[p] not in stored["pairs"]]
    if len(missing) < len(pairs):
        print(f"{store}: reused {len(pairs) - len(missing)} of {len(pairs)} pairs", flush=True)
    if missing:
        started = not ray.is_initialized()
        ensure_ray()  # RAY_ADDRESS set: the cluster's CPUs play the pairs
        try:
            t0 = time.perf_counter()
            paths = [e["path"] for e in entries]
            launched = launch_pairs(named, paths, scenario, episodes, seeds, 1.0, only=missing)
            results = ray.get([launched[p] for p in missing])
            stored["walls"].append([len(missing), time.perf_counter() - t0])
        finally:
            if started:
                ray.shutdown()
        stored["pairs"].update({keys[p]: r for p, r in zip(missing, results, strict=True)})
        store.parent.mkdir(parents=True, exist_ok=True)
        store.write_text(json.dumps(stored))
    out = report(req, {p: stored["pairs"][keys[p]] for p in pairs})
    out["wall_s"] = sum(w for _, w in stored["walls"])  # every pair stored, not only these
    out["battles"] = len(pairs) * 2 * episodes * len(seeds)
    out["scenario"] = scenario.model_dump(mode="json")
    return out


def br_targets(entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One final team per algorithm to exploit: a self-play run's red team where there is one."""
    picks = []
    for group in ("maddpg", "masac"):
        finals = [e for e in entries if e["group"] == group]
        pick = next((e for e in finals if e["name"].startswith("paper-")), None) or next(
            iter(finals), None
        )
        if pick is not None:
            picks.append(pick)
    return picks


def exploitability(
    target: dict[str, Any], algorithm: str, episodes: int, seed: int, snapshots: int = 1
) -> dict[str, Any]:
    """A fresh best response, the learning tests' recipe, trained against ``target``'s team.

    It trains with the recipe's boundary reward term (the same battles, a shaped reward); the
    evaluation and the reward gap use the runs' own scenario.  With ``snapshots > 1`` the
    stage evaluated is the best of that many, chosen on other battles (``best_response``).
    """
    import torch
    from learn_vs_greedy import RECIPES, recipe_team

    from agents.best_response import best_response
    from agents.run_config import FrozenTeam
    from envs.config import ScenarioConfig

    torch.set_num_threads(2)
    recipe = RECIPES["learning-test"]
    scenario = ScenarioConfig.model_validate(target["scenario"])
    t0 = time.perf_counter()
    r = best_response(
        FrozenTeam(checkpoint=target["path"], team=target["policy"]["team"]),
        recipe_team(algorithm, "learning-test"),
        scenario,
        episodes,
        n_battles=recipe["n_battles"],
        seed=seed,
        eval_episodes=100,
        train_rewards=scenario.rewards.model_copy(update={"boundary": recipe["boundary"]}),
        snapshots=snapshots,
    )
    print(f"best response to {target['name']}: {time.perf_counter() - t0:.0f} s", flush=True)
    return {**r.as_dict(), "target": target["name"], "group": target["group"]}


def table_best_response(table: dict[str, Any], target: str) -> dict[str, Any] | None:
    """The policy with the highest payoff against ``target`` in a cross-play table, other than
    the target and the policies of its own run (a run's red and blue trained together)."""
    names = table["names"]
    t = names.index(target)
    run = target.rsplit("-", 1)[0]
    rows = [
        (table["payoff"][i][t], i)
        for i, n in enumerate(names)
        if i != t and not n.startswith(f"{run}-") and table["payoff"][i][t] is not None
    ]
    if not rows:
        return None
    payoff, i = max(rows)
    return {"name": names[i], "payoff": payoff, **table["results"][i][t]}


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _ci(ci: list[float]) -> str:
    return f"{100 * ci[0]:.0f}-{100 * ci[1]:.0f}%"


def heatmap(table: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = table["names"]
    m = np.array([[np.nan if v is None else v for v in row] for row in table["payoff"]])
    size = max(5.0, 0.42 * len(names) + 2)
    fig, ax = plt.subplots(figsize=(size + 1.5, size), dpi=110)
    im = ax.imshow(m, cmap="RdBu_r", vmin=-1, vmax=1)
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_title("cross-play: row's win rate - loss rate", fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.04)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def verdicts(runs: list[dict[str, Any]], cp: dict[str, Any], br: list[dict[str, Any]]) -> list[str]:
    """Each claim of the paper, and whether these measurements support it."""
    lines = []
    pop = next(
        (p for p in cp["populations"] if {p["rows_group"], p["cols_group"]} == {"maddpg", "masac"}),
        None,
    )
    if pop is not None:
        v = pop["value"] if pop["rows_group"] == "masac" else -pop["value"]
        if v > 0.05:
            verdict = "MASAC teams are the stronger population: the claim holds here."
        elif v < -0.05:
            verdict = "MADDPG teams are the stronger population: the claim is **not reproduced**."
        else:
            verdict = (
                "neither population is stronger (within 0.05 of an even game): the claim is "
                "**not reproduced**."
            )
        lines.append(
            f"* **MASAC reaches a better equilibrium than MADDPG.** In the game between the "
            f"MASAC and MADDPG teams, the value for MASAC is {v:+.3f} (win rate minus loss "
            f"rate at the equilibrium): {verdict}"
        )
    ratings = {r["name"]: r for r in cp["ratings"]}
    by_group: dict[str, list[float]] = {}
    for name, group in ((n, g) for g, ns in cp["groups"].items() for n in ns):
        by_group.setdefault(group, []).append(ratings[name]["mu"])
    if "maddpg" in by_group and "masac" in by_group:
        lines.append(
            f"* Mean rating (mu): MASAC teams {np.mean(by_group['masac']):.2f}, MADDPG teams "
            f"{np.mean(by_group['maddpg']):.2f}, scripted rungs "
            f"{np.mean(by_group.get('scripted', [np.nan])):.2f}."
        )
    for algo in ("maddpg", "masac"):
        for p in cp["populations"]:
            groups = (p["rows_group"], p["cols_group"])
            stage = next((g for g in groups if g.startswith(f"{algo}-e")), None)
            if algo not in groups or stage is None:
                continue
            v = p["value"] if p["rows_group"] == algo else -p["value"]
            verdict = (
                "the final teams are stronger: training still improved them."
                if v > 0.05
                else "the final teams are weaker than the earlier ones."
                if v < -0.05
                else "no clear difference (within 0.05 of an even game): training had levelled off."
            )
            lines.append(
                f"* **{algo.upper()} after episode {stage.removeprefix(f'{algo}-e')}.** In the "
                f"game between every run's final {algo.upper()} teams and the same runs' teams "
                f"at that episode, the value for the final teams is {v:+.3f}: {verdict}"
            )
    selfplay = [r for r in runs if r["red"] == r["blue"] == "maddpg"]
    if selfplay:
        gaps = [abs(r["win_rates"]["red"] - r["win_rates"]["blue"]) for r in selfplay]
        expl = next((b for b in br if b["group"] == "maddpg"), None)
        text = (
            f"* **MADDPG self-play reaches an equilibrium in 5 vs 5.** At the end of the "
            f"{len(selfplay)} MADDPG self-play runs, red and blue win rates differ by "
            f"{', '.join(f'{100 * g:.0f}' for g in gaps)} points. "
        )
        if expl is not None:
            w = expl["vs_target"]
            base = expl["target_self_play"]["win_rate"]
            best = table_best_response(cp["table"], expl["target"])
            text += (
                f"A fresh best response trained for {expl['episodes']} episodes wins "
                f"{_pct(w['win_rate'])} ({_ci(w['win_rate_ci95'])}) against a final MADDPG "
                f"team ({expl['target']}), against {_pct(base)} for that team in self-play"
            )
            if best is not None:
                text += (
                    f"; the best policy in the cross-play table against it, {best['name']}, "
                    f"wins {_pct(best['win_rate'])} ({_ci(best['win_rate_ci95'])})"
                )
            exploiters = [
                name
                for name, r in (
                    ("the trained best response", w),
                    ("its untrained network", expl["untrained_vs_target"]),
                    ("the table's best", best),
                )
                if r is not None and r["win_rate_ci95"][0] > base
            ]
            text += (
                f": the team is exploitable ({' and '.join(exploiters)} beat its self-play "
                "win rate beyond the 95% interval), so the self-play end point is **not a "
                "Nash equilibrium** (only a stationary point of the training)."
                if exploiters
                else ": no exploit found at this budget. That is weak evidence, not a proof "
                "of equilibrium: a best response this short is a weak learner (compare its "
                "result with the untrained network's)."
            )
        lines.append(text)
    return lines


def _shown(p: dict[str, Any]) -> bool:
    """A population game worth a line: final teams and rungs, or an algorithm against its past."""
    rows, cols = p["rows_group"], p["cols_group"]
    if "-e" not in rows and "-e" not in cols:
        return True
    return cols.startswith(f"{rows}-e") or rows.startswith(f"{cols}-e")


def write_report(out: Path, data: dict[str, Any], figures: Path) -> None:
    cp, br, runs = data["crossplay"], data["exploitability"], data["runs"]
    names = cp["table"]["names"]
    L = [
        "# Results: what of the paper reproduces",
        "",
        f"Generated by `docs/scripts/results_report.py` on {data['date']} "
        f"({data['machine']}). Every number below comes from the runs in `{data['runs_dir']}` "
        "and this script's own evaluation. Re-run the script to regenerate this page.",
        "",
        "## Runs",
        "",
        "| run | red | blue | episodes | wall time | final win rate red / blue / draws |",
        "|---|---|---|---:|---:|---|",
    ]
    for r in runs:
        w = r["win_rates"]
        L.append(
            f"| {r['run']} | {r['red']} | {r['blue']} | {r['episodes']} | {r['wall_s']:.0f} s"
            + (" (last leg: resumed)" if r.get("resumed") else "")
            + " "
            f"| {_pct(w['red'])} / {_pct(w['blue'])} / {_pct(w['draw'])} |"
        )
    budget = {r["episodes"] for r in runs}
    L += [
        "",
        f"Episodes per run: {', '.join(map(str, sorted(budget)))} "
        "(the paper's Table 1 budget is 6000).",
        "",
        "Figures 5-8 with seed bands (`docs/scripts/reproduce.py figures`):",
        "",
    ]
    link = Path(os.path.relpath(figures, out.parent))
    for f in sorted(figures.glob("repro-*.png")):
        L.append(f"![{f.stem}]({link / f.name})")
    L += [
        "",
        "## Cross-play",
        "",
        f"There are {len(names)} policies: the final red and blue team of every run"
        + (
            f", the teams of every run's checkpoint nearest to episode "
            f"{', '.join(map(str, data['stages']))} (groups `<algorithm>-e<episode>`)"
            if data.get("stages")
            else ""
        )
        + f", and the scripted ladder. Every pair plays {data['episodes']} battles per seed on "
        f"each side (seeds {data['seeds']}) with greedy actions: {cp['battles']} battles, "
        f"{cp['wall_s']:.0f} s as Ray tasks. Entry: the row's win rate minus its loss rate.",
        "",
        f"![cross-play]({link / 'results-crossplay.png'})",
        "",
    ]
    payoff = np.array([[np.nan if v is None else v for v in row] for row in cp["table"]["payoff"]])
    np.fill_diagonal(payoff, np.nan)
    mean_payoff = dict(zip(names, np.nanmean(payoff, axis=1), strict=True))
    rung = {n: names.index(n) for n in SCRIPTED if n in names}
    group_of = {n: g for g, ns in cp["groups"].items() for n in ns}
    L += [
        "## Ratings (Plackett-Luce, openskill) and payoffs",
        "",
        "Mean payoff: the policy's win rate minus loss rate, averaged over every other policy. "
        "The last columns give its payoff against each scripted rung. The full table is in "
        f"`{link / 'results.json'}`.",
        "",
        "| policy | group | mu | sigma | mu - 3 sigma | mean payoff | "
        + " | ".join(f"vs {n}" for n in rung)
        + " |",
        "|---|---|---:|---:|---:|---:|" + "---:|" * len(rung),
    ]
    for r in cp["ratings"]:
        i = names.index(r["name"])
        cells = " | ".join("-" if i == j else f"{payoff[i, j]:+.2f}" for j in rung.values())
        L.append(
            f"| {r['name']} | {group_of[r['name']]} | {r['mu']:.2f} | {r['sigma']:.2f} "
            f"| {r['ordinal']:.2f} | {mean_payoff[r['name']]:+.2f} | {cells} |"
        )
    eq = cp["equilibrium"]
    L += [
        "",
        "## Meta-game equilibrium",
        "",
        "This is the Nash equilibrium of the zero-sum game between all policies, found by "
        "linear programming. Its support:",
        "",
    ]
    for k, v in sorted(eq["rows"].items(), key=lambda kv: -kv[1]):
        if v > 1e-6:
            L.append(f"* {k}: {v:.3f}")
    L += ["", "Between populations (the rows' value at their equilibrium):", ""]
    for p in filter(_shown, cp["populations"]):
        L.append(f"* {p['rows_group']} against {p['cols_group']}: {p['value']:+.3f}")
    L += [
        "",
        "## Approximate exploitability",
        "",
        "A fresh best response trains against a frozen final team, which plays blue, for a "
        "fixed budget: "
        + (
            f"{br[0]['learner'].upper()} with the learning tests' recipe "
            "(`docs/scripts/learn_vs_greedy.py --recipe learning-test`: learning rates 1e-3, "
            "gamma 0.98, 64 battles at once, one update per 32 steps, and the boundary reward "
            "term in training only). "
            if br
            else ""
        )
        + (
            "The budget is trained in equal legs; after each, the learner plays the target on "
            "other battles than the evaluation's, and the stage with the best payoff there is "
            "the one evaluated. "
            if any(b.get("snapshots") for b in br)
            else ""
        )
        + "It is then evaluated greedily on both sides, over 100 battles per side, "
        "on the runs' own scenario and reward. Its win rate is a lower bound on how "
        "exploitable the team is.",
        "",
        "| target | best response win rate (95% CI) | untrained | target vs itself "
        "| reward gap | budget | stage evaluated | wall |",
        "|---|---|---:|---:|---:|---:|---|---:|",
    ]
    for b in br:
        w = b["vs_target"]
        stages = b.get("snapshots") or []
        chosen = f"episode {b['chosen_episode']} of {len(stages)} stages" if stages else "the last"
        L.append(
            f"| {b['target']} | {_pct(w['win_rate'])} ({_ci(w['win_rate_ci95'])}) | "
            f"{_pct(b['untrained_vs_target']['win_rate'])} | "
            f"{_pct(b['target_self_play']['win_rate'])} | {b['reward_gap']:+.1f} | "
            f"{b['episodes']} episodes | {chosen} | {b['wall_s']:.0f} s |"
        )
    L += [
        "",
        "The cross-play table gives a second lower bound at no extra cost: the policy in it "
        "that does best against each target (its own run's other team excluded).",
        "",
        "| target | best in the table | its win rate (95% CI) | its payoff |",
        "|---|---|---|---:|",
    ]
    for b in br:
        best = table_best_response(cp["table"], b["target"])
        if best is not None:
            L.append(
                f"| {b['target']} | {best['name']} | {_pct(best['win_rate'])} "
                f"({_ci(best['win_rate_ci95'])}) | {best['payoff']:+.2f} |"
            )
    L += ["", "## The paper's claims", ""] + verdicts(runs, cp, br) + [""]
    out.write_text("\n".join(L) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / "repro")
    ap.add_argument("--episodes", type=int, default=50, help="battles per seed and side")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument(
        "--stages",
        type=int,
        nargs="*",
        default=[3000],
        help="also play the teams of the checkpoints at these episodes (training stages)",
    )
    ap.add_argument("--br-episodes", type=int, default=1536, help="best-response budget")
    ap.add_argument("--br-algorithm", choices=("maddpg", "masac"), default="maddpg")
    ap.add_argument(
        "--br-snapshots",
        type=int,
        default=4,
        help="training stages of the best response to choose from (on other battles)",
    )
    ap.add_argument(
        "--only",
        choices=("exploitability", "crossplay"),
        help="compute (and store) this step only, without writing the report",
    )
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results.md")
    ap.add_argument("--figures", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args(argv)
    entries, runs = collect_policies(args.runs, tuple(args.stages))
    if not runs:
        raise SystemExit(f"no finished runs in {args.runs}: run reproduce.py train first")
    print(f"{len(entries)} policies from {len(runs)} runs", flush=True)
    store = args.runs / "report"
    br = []
    if args.only in (None, "exploitability"):
        for t in br_targets(entries):
            key = {
                "target": file_stamp(t["path"]),
                "team": t["policy"]["team"],
                "algorithm": args.br_algorithm,
                "episodes": args.br_episodes,
                "seed": 0,
                "snapshots": args.br_snapshots,
            }
            compute = partial(
                exploitability, t, args.br_algorithm, args.br_episodes, 0, args.br_snapshots
            )
            br.append(cached(store / f"exploitability-{t['name']}.json", key, compute))
        if args.only:
            return 0
    cp = crossplay(entries, args.episodes, args.seeds, store / "crossplay-pairs.json")
    print(f"cross-play: {cp['battles']} battles in {cp['wall_s']:.0f} s", flush=True)
    if args.only:
        return 0
    data = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}",
        "runs_dir": str(
            args.runs.relative_to(ROOT) if args.runs.is_relative_to(ROOT) else args.runs
        ),
        "episodes": args.episodes,
        "seeds": args.seeds,
        "stages": sorted(
            {int(e["group"].rsplit("-e", 1)[1]) for e in entries if "-e" in e["group"]}
        ),
        "runs": runs,
        "crossplay": cp,
        "exploitability": br,
    }
    figures = args.figures
    figures.mkdir(parents=True, exist_ok=True)
    heatmap(cp["table"], figures / "results-crossplay.png")
    # Compact (0.9 MB at 51 policies): the table is for scripts; the page is for people.
    (figures / "results.json").write_text(json.dumps(data, default=float))
    write_report(args.out, data, figures)
    print(f"wrote {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
