"""Does shot placement alone beat tactical?  A scripted probe beside the shot reward term.

    python docs/scripts/shot_probe.py --battles 1000 --jsonl docs/figures/shot-probe.jsonl

Plays, as red against the tactical rung on the validation battles of ``onpolicy.py shots``
(seed 9100), the tactical rung itself and tactical with **tail discipline**: a UAV whose
lock is one step from firing, on no target whose tail it sits on (the target's defend-angle
cosine at least ``--min-cos-de``, as its own picture and measured range say, within the
vulnerable range), switches its jammer on for that step, which drops its locks (a jamming
UAV holds none), so it declines the shot and keeps flying tactical's pursuit; and the same
declining only while it is jammed; and tactical with **escort jamming** (a UAV building no
lock jams while an enemy an ally is locking is within ``--escort-range``).  One JSON line per
variant: both sides' missiles as ``onpolicy.shot_counts`` counts them (fired, hit, jammed,
jammed by the target's own jammer, at an unarmed target, at a target committed on an ally,
from the tail, beyond reach) and red's W/D/L.  It answers whether the odds of each shot,
which the shot term (``docs/environment.md``) pays, are what holds a team at about half its
battles against tactical: the variant's hit rate rises far above tactical's, its wins do not
(``docs/league.md``, "The shot term"); and whether jamming for an ally's shot wins: it makes
red harder to hit, not deadlier (``docs/league.md``, "Who jams the shots").
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # onpolicy, beside this script

import onpolicy

from envs import scripted
from envs.config import ScenarioConfig
from envs.state import BattleState

SCENARIO = {"action_mode": "heading", "slot_order": "nearest"}  # the MAPPO presets' battle


JamRule = Callable[[scripted.TeamView, BattleState, ScenarioConfig, str], np.ndarray]


def jam_when(rule: JamRule) -> Any:
    """Tactical with its jammer also on where ``rule(view, state, cfg, team)`` (B, n) holds."""
    tactical = scripted.make_policy("tactical")

    def policy(
        state: BattleState, cfg: ScenarioConfig, team: str, rng: np.random.Generator
    ) -> np.ndarray:
        view = scripted.team_view(state, cfg, team)  # the one view tactical and the rule read
        act = np.array(tactical.on_view(view, cfg, rng))
        act[..., 2] = np.where(rule(view, state, cfg, team), 1.0, act[..., 2])
        return act

    return policy


def tail_discipline(min_cos_de: float, jammed_only: bool = False) -> Any:
    """Tactical that declines a shot about to be fired from off every target's tail."""

    def decline(
        view: scripted.TeamView, state: BattleState, cfg: ScenarioConfig, team: str
    ) -> np.ndarray:
        _, cos_de = scripted._pair_cosines(view)
        ripe = view.lock >= cfg.lock_steps - 1  # one more step of lock fires
        tail = (cos_de >= min_cos_de) & (view.dist <= np.asarray(view.enemy_ac.vulnerable_range))
        out = (ripe & ~tail).any(-1) & ~(ripe & tail).any(-1) & (view.missiles > 0)
        if jammed_only:
            own = slice(0, cfg.n_red) if team == "red" else slice(cfg.n_red, None)
            out &= state.jammed[:, own] > 0
        return out  # type: ignore[no-any-return]

    return jam_when(decline)


def escort_jamming(escort_range: float) -> Any:
    """Tactical whose UAVs that build no lock of their own jam while an enemy that an ally is
    locking sits within ``escort_range`` of them.  The locked enemy is then jammed: its
    measured ranges read 0.5 to 1.5 times the truth, so its own locks flicker and it misreads
    how near a nose on it is.  The escort gives up nothing it had (a UAV building no lock has
    no lock to drop)."""

    def escort(
        view: scripted.TeamView, state: BattleState, cfg: ScenarioConfig, team: str
    ) -> np.ndarray:
        building = (view.lock > 0) & view.seen  # (B, n, m) locks under way
        locked = building.any(axis=1)  # (B, m) enemies an ally is locking
        idle = ~building.any(axis=-1) & view.alive
        near = ((view.dist <= escort_range) & locked[:, None, :]).any(axis=-1)
        return idle & near  # type: ignore[no-any-return]

    return jam_when(escort)


def probe_rows(battles: int, min_cos_de: float, escort_range: float = 400.0) -> list[dict]:
    """Tactical, its two tail-discipline variants and escort jamming as red against tactical."""
    scenario = ScenarioConfig(**SCENARIO)
    seed = onpolicy.VALIDATION_SEEDS[0]
    tactical = scripted.make_policy("tactical")
    variants = {
        "tactical": tactical,
        "tail discipline": tail_discipline(min_cos_de),
        "tail discipline while jammed": tail_discipline(min_cos_de, jammed_only=True),
        "escort jamming": escort_jamming(escort_range),
    }
    return [
        {
            "red": name,
            "opponent": "tactical",
            "seed": seed,
            "battles": battles,
            "min_cos_de": min_cos_de,
            "escort_range": escort_range,
            "team": onpolicy.shot_counts(policy, tactical, scenario, battles, seed),
        }
        for name, policy in variants.items()
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--battles", type=int, default=1000, help="validation battles (red side)")
    p.add_argument(
        "--min-cos-de",
        type=float,
        default=0.7071,
        help="the target's defend-angle cosine that counts as its tail (0.7071: 45 degrees)",
    )
    p.add_argument(
        "--escort-range",
        type=float,
        default=400.0,
        help="metres from an enemy an ally is locking within which an idle UAV jams (400: "
        "the jamming bubble)",
    )
    p.add_argument("--jsonl", type=Path, default=None, help="append the rows here")
    args = p.parse_args(argv)
    rows = probe_rows(args.battles, args.min_cos_de, args.escort_range)
    onpolicy._emit(iter(rows), args.jsonl)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
