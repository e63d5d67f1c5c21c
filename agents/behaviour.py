"""How a team fights, not only whether it wins: shots, hits, deaths by cause and jammer use.

``behaviour(red, blue, cfg, battles, seed)`` plays ``battles`` battles once each (red and
blue as given, greedy actions for learned policies) and counts, for each team:

* ``fired`` and ``hit_rate``: missiles fired and the share that hit;
* ``deaths`` by cause (``missile``, ``collision``, ``boundary``);
* ``jam``: the share of its UAVs' live steps with the jammer on, split by whether the UAV had
  a live enemy inside its own attack zone (true geometry: range <= d_ac, attack angle <=
  theta_ac) at the start of the step (``jam_in_zone``) or not (``jam_out_of_zone``), and the
  number of such in-zone steps (``zone_steps``).  A jamming UAV's locks reset, so a team that
  jams as often with a shot as without one fires little;
* ``speed`` (m/s) and ``thrust`` (command), averaged over live steps.

It is the diagnosis behind the 5 vs 5 notes in ``docs/agents.md``
(``docs/scripts/behaviour.py`` prints it for checkpoints and rungs).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs import core
from envs.aircraft import rows
from envs.config import ScenarioConfig
from envs.policy import Policy, joint_actions
from envs.state import DEATH_CAUSES, BattleState


def in_own_attack_zone(state: BattleState, cfg: ScenarioConfig) -> np.ndarray:
    """(B, A): a live enemy sits in the UAV's attack zone (true range and attack angle)."""
    tb = core.tables(cfg)
    pw = core.pairwise(state.pos, state.heading)
    live = tb.enemy[None] & state.alive[:, :, None] & state.alive[:, None, :]
    ac = tb.ac
    zone = (pw.dist <= rows(ac.attack_range)) & (pw.cos_ac >= rows(ac.cos_attack)) & live
    return zone.any(axis=-1)


def behaviour(
    red: Policy, blue: Policy, cfg: ScenarioConfig, battles: int = 200, seed: int = 1001
) -> dict[str, Any]:
    """Counts for each team over ``battles`` battles played to their end (see module doc)."""
    if battles < 1:
        raise ValueError(f"battles must be at least 1, got {battles}")
    rng = np.random.default_rng(seed)
    state = core.reset(cfg, rng, battles)
    red_mask = core.tables(cfg).red
    sides = {"red": red_mask, "blue": ~red_mask}
    totals = {
        team: dict.fromkeys(
            ("fired", "hits", "live_steps", "jam", "zone_steps", "jam_in_zone", "speed", "thrust"),
            0.0,
        )
        for team in sides
    }
    outcome = np.zeros(battles, dtype=np.int8)
    done = np.zeros(battles, dtype=bool)
    for _ in range(cfg.max_steps):
        actions = joint_actions(state, cfg, red, blue, rng)
        zone = in_own_attack_zone(state, cfg)
        jam = np.clip(actions[..., 2], -1.0, 1.0) > 0
        live = state.alive & ~done[:, None]
        for team, m in sides.items():
            t, lv = totals[team], live[:, m]
            t["live_steps"] += lv.sum()
            t["jam"] += (jam[:, m] & lv).sum()
            t["zone_steps"] += (zone[:, m] & lv).sum()
            t["jam_in_zone"] += (jam[:, m] & zone[:, m] & lv).sum()
            t["speed"] += state.speed[:, m][lv].sum()
            t["thrust"] += np.clip(actions[:, m, 1], -1.0, 1.0)[lv].sum()
        state, res = core.step(state, actions, cfg, autoreset=False)
        for team, m in sides.items():
            totals[team]["fired"] += (res.fired[:, m] & ~done[:, None]).sum()
            totals[team]["hits"] += (res.hit[:, m] & ~done[:, None]).sum()
        ended = res.done & ~done
        outcome[ended] = res.outcome[ended, 0]
        done |= res.done
        if done.all():
            break
    report: dict[str, Any] = {
        "battles": battles,
        "red_wins": int((outcome == 1).sum()),
        "draws": int((outcome == 0).sum()),
        "red_losses": int((outcome == -1).sum()),
    }
    for team, m in sides.items():
        t = totals[team]
        causes = state.death_cause[:, m]
        out_of_zone = t["live_steps"] - t["zone_steps"]
        report[team] = {
            "fired": int(t["fired"]),
            "hit_rate": round(t["hits"] / max(t["fired"], 1.0), 3),
            "deaths": {
                name: int((causes == code).sum()) for code, name in DEATH_CAUSES.items() if code
            },
            "jam": round(t["jam"] / max(t["live_steps"], 1.0), 3),
            "zone_steps": int(t["zone_steps"]),
            "jam_in_zone": round(t["jam_in_zone"] / max(t["zone_steps"], 1.0), 3),
            "jam_out_of_zone": round((t["jam"] - t["jam_in_zone"]) / max(out_of_zone, 1.0), 3),
            "speed": round(t["speed"] / max(t["live_steps"], 1.0), 2),
            "thrust": round(t["thrust"] / max(t["live_steps"], 1.0), 3),
        }
    return report
