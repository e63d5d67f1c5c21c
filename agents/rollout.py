"""B battles stepped together by both teams' controllers: joint transitions and finished episodes.

    runner = BattleRunner(cfg, controllers, n_battles, seed=(run_seed, 1), act_rng=rng)
    transitions, episodes = runner.step(explore=True)

Both the single-process trainer and the Ray rollout workers use this one loop.  A step's
transition is held back one step (``pending``) so that it can carry the joint action of the
next step, which critics that condition on the opponents' next actions need; so the first
call returns no transitions, and a runner that stops loses its last pending step.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from agents.teams import Controller
from envs import core
from envs.config import ScenarioConfig

TEAMS = ("red", "blue")


@dataclass(frozen=True)
class EpisodeResult:
    """A finished battle, as a rollout saw it (numbered later by ``agents.metrics.EpisodeLog``)."""

    length: int
    red_outcome: int  # +1 win, 0 draw, -1 loss
    blue_outcome: int
    red_return: float
    blue_return: float
    red_kills: int
    blue_kills: int


class BattleRunner:
    def __init__(
        self,
        cfg: ScenarioConfig,
        teams: Mapping[str, Controller],
        n_battles: int,
        *,
        reset_rng: np.random.Generator,
        act_rng: np.random.Generator,
    ) -> None:
        self.cfg = cfg
        self.teams = teams
        self.n_battles = n_battles
        self.red = core.tables(cfg).red
        self.rng = act_rng
        self.state = core.reset(cfg, reset_rng, n_battles)
        self.obs = core.observations(self.state, cfg)
        self.gstate = core.global_states(self.state, cfg)
        self.pending: dict[str, np.ndarray] | None = None
        self.returns = np.zeros((n_battles, cfg.n_agents))
        # A learner with a teacher rung: every transition carries the teacher's actions too.
        self.teaching = any(c.teacher is not None for c in teams.values())

    def actions(self, explore: bool) -> np.ndarray:
        """Both teams' joint actions (B, A, 3); a down UAV's action is zero."""
        acts = np.concatenate(
            [self.teams[t].act(self.obs, self.state, self.cfg, self.rng, explore) for t in TEAMS],
            axis=1,
        )
        return np.where(self.state.alive[..., None], acts, 0.0).astype(np.float32)

    def teacher_actions(self) -> np.ndarray:
        """What each team's teacher rung would do in the current states (B, A, 3); zeros for
        teams without one and for down UAVs."""
        labels = np.concatenate(
            [self.teams[t].teach(self.state, self.cfg, self.rng) for t in TEAMS], axis=1
        )
        return np.where(self.state.alive[..., None], labels, 0.0).astype(np.float32)

    def step(
        self, explore: bool = True
    ) -> tuple[dict[str, np.ndarray] | None, list[EpisodeResult]]:
        """Step every battle once: the transitions completed by it and the finished episodes."""
        cfg = self.cfg
        actions = self.actions(explore)
        labels = self.teacher_actions() if self.teaching else None
        done_transitions = None
        if self.pending is not None:
            self.pending["next_actions"] = actions
            done_transitions = self.pending
        self.state, res = core.step(self.state, actions, cfg)
        ended = res.ended if res.ended is not None else self.state
        final_g = core.global_states(ended, cfg)
        self.pending = {
            "obs": self.obs,
            "actions": actions,
            "rewards": res.reward,
            "next_obs": res.final_obs,
            "done": res.terminated | res.truncated,
            "active": res.active,
            "state": self.gstate,
            "next_state": final_g,
        }
        if labels is not None:
            self.pending["teacher"] = labels
        self.obs = res.obs
        self.gstate = core.global_states(self.state, cfg) if res.ended is not None else final_g
        self.returns += res.reward
        return done_transitions, self._finished(res, ended)

    def _finished(self, res: core.StepResult, ended: object) -> list[EpisodeResult]:
        done = np.flatnonzero(res.done)
        kills = ended.kills  # type: ignore[attr-defined]
        red = self.red
        out = [
            EpisodeResult(
                length=int(res.length[b]),
                red_outcome=int(res.outcome[b, 0]),
                blue_outcome=int(res.outcome[b, 1]),
                red_return=float(self.returns[b, red].sum()),
                blue_return=float(self.returns[b, ~red].sum()),
                red_kills=int(kills[b, red].sum()),
                blue_kills=int(kills[b, ~red].sum()),
            )
            for b in done
        ]
        self.returns[done] = 0.0
        return out

    def restore_observations(self) -> None:
        """Recompute ``obs`` and ``gstate`` after ``state`` was replaced (a checkpoint)."""
        self.obs = core.observations(self.state, self.cfg)
        self.gstate = core.global_states(self.state, self.cfg)
