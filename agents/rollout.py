"""B battles stepped together by both teams' controllers: joint transitions and finished episodes.

    runner = BattleRunner(cfg, controllers, n_battles, seed=(run_seed, 1), act_rng=rng)
    transitions, episodes = runner.step(explore=True)

Both the single-process trainer and the Ray rollout workers use this one loop.  A step's
transition is held back one step (``pending``) so that it can carry the joint action of the
next step, which critics that condition on the opponents' next actions need; so the first
call returns no transitions, and a runner that stops loses its last pending step.  Joint
transitions are built only for runs with an off-policy (replay) learner.

A team whose learner is on-policy (MAPPO, IPPO) acts through its behaviour policy's
``explore`` and its steps go to a ``SegmentRecorder``; each time ``segment_steps`` steps are
in, ``take_segments`` hands out the finished segment (with the value of the observation
after its last step, for bootstrapping).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from agents.segments import Segment, SegmentRecorder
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
    opponent: str = ""  # the league member blue played, where blue is a league


class BattleRunner:
    def __init__(
        self,
        cfg: ScenarioConfig,
        teams: Mapping[str, Controller],
        n_battles: int,
        *,
        reset_rng: np.random.Generator,
        act_rng: np.random.Generator,
        record_transitions: bool = True,
        segment_steps: int | None = None,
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
        # An off-policy learner with a teacher rung: every transition carries the teacher's
        # actions too (an on-policy learner's labels go into its segments instead).
        self.teaching = any(c.teacher is not None and c.on_policy is None for c in teams.values())
        self.record_transitions = record_transitions
        self.recorders: dict[str, SegmentRecorder] = {}
        for t, c in teams.items():
            if c.on_policy is not None:
                if segment_steps is None:
                    raise ValueError(f"the {t} team learns on-policy: segment_steps is needed")
                self.recorders[t] = SegmentRecorder(t, c.spec, segment_steps)
        self.segments: list[Segment] = []  # finished, not yet taken
        # Where the loop's time goes: the learners' networks, the scripted or frozen teams'
        # decisions, and the simulator (step, observations, global state).
        self.seconds = {"inference": 0.0, "scripted": 0.0, "simulation": 0.0}
        self.league = teams["blue"].league  # blue as an opponent pool: each battle its member
        if self.league is not None:
            self.league.draw(np.arange(n_battles), self.rng)

    def actions(self, explore: bool) -> np.ndarray:
        """Both teams' joint actions (B, A, 3); a down UAV's action is zero.  With
        ``explore`` an on-policy team's behaviour step goes to its segment recorder."""
        parts = []
        for t in TEAMS:
            c, recorder = self.teams[t], self.recorders.get(t)
            t0 = time.perf_counter()
            labelling = 0.0  # the teacher rung's share, timed as scripted decisions
            if explore and recorder is not None:
                assert c.on_policy is not None
                own = self.obs[:, c.spec.own]
                step = c.on_policy.explore(own, self.gstate, self.rng)
                # Labels only while the imitation weight is above 0, decided per segment: a
                # segment begun after the decay's end costs no teacher at all.
                label = None
                if c.labels_due() if recorder.starting else recorder.labelled:
                    t1 = time.perf_counter()
                    label = c.teach(self.state, self.cfg, self.rng)
                    labelling = time.perf_counter() - t1
                recorder.act(own, self.gstate, step, label)
                parts.append(step.actions)
            else:
                parts.append(c.act(self.obs, self.state, self.cfg, self.rng, explore))
            kind = "scripted" if c.policy is not None or c.league is not None else "inference"
            self.seconds[kind] += time.perf_counter() - t0 - labelling
            self.seconds["scripted"] += labelling
        acts = np.concatenate(parts, axis=1)
        return np.where(self.state.alive[..., None], acts, 0.0).astype(np.float32)

    def teacher_actions(self) -> np.ndarray:
        """What each off-policy team's teacher rung would do in the current states (B, A, 3);
        zeros for the other teams (an on-policy team's labels go into its segments, ``actions``)
        and for down UAVs.  A team whose imitation weight has decayed to 0 gets NaN,
        "unlabelled", and its rung is not run: the labels would go unused, and the learner
        leaves unlabelled transitions out of its teacher term (``agents.offpolicy``) should
        its own weight still be above 0 while a worker's count has passed the decay's end."""
        parts = []
        for t in TEAMS:
            c = self.teams[t]
            shape = (self.n_battles, c.spec.n_agents, 3)
            if c.teacher is None or c.on_policy is not None:
                parts.append(np.zeros(shape))
            elif c.labels_due():
                parts.append(c.teach(self.state, self.cfg, self.rng))
            else:
                parts.append(np.full(shape, np.nan))
        labels = np.concatenate(parts, axis=1)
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
        t0 = time.perf_counter()
        self.state, res = core.step(self.state, actions, cfg)
        ended = res.ended if res.ended is not None else self.state
        final_g = core.global_states(ended, cfg)
        if self.record_transitions:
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
        self.gstate = final_g
        if res.ended is not None:  # the battles that reset start from their fresh states
            fresh = np.flatnonzero(res.done)
            self.gstate = final_g.copy()
            self.gstate[fresh] = core.global_states(self.state.take(fresh), cfg)
        self.seconds["simulation"] += time.perf_counter() - t0
        self.returns += res.reward
        if explore:
            self._record_outcomes(res)
        return done_transitions, self._finished(res, ended)

    def _record_outcomes(self, res: core.StepResult) -> None:
        """Each on-policy team's rewards, episode ends and active UAVs of the step; a full
        segment is closed with the values of the observations it leads into."""
        done = res.terminated | res.truncated
        for t, recorder in self.recorders.items():
            c = self.teams[t]
            own = c.spec.own
            recorder.outcome(res.reward[:, own], done[:, own], res.active[:, own])
            if recorder.full:
                assert c.on_policy is not None
                t0 = time.perf_counter()
                last = c.on_policy.values(self.obs[:, own], self.gstate)
                self.seconds["inference"] += time.perf_counter() - t0
                self.segments.append(recorder.finish(last))

    def take_segments(self) -> list[Segment]:
        """The segments finished since the last call, oldest first."""
        out, self.segments = self.segments, []
        return out

    def _finished(self, res: core.StepResult, ended: object) -> list[EpisodeResult]:
        done = np.flatnonzero(res.done)
        kills = ended.kills  # type: ignore[attr-defined]
        red = self.red
        opponents = self.league.opponents(done) if self.league is not None else [""] * len(done)
        out = [
            EpisodeResult(
                length=int(res.length[b]),
                red_outcome=int(res.outcome[b, 0]),
                blue_outcome=int(res.outcome[b, 1]),
                red_return=float(self.returns[b, red].sum()),
                blue_return=float(self.returns[b, ~red].sum()),
                red_kills=int(kills[b, red].sum()),
                blue_kills=int(kills[b, ~red].sum()),
                opponent=opponent,
            )
            for b, opponent in zip(done, opponents, strict=True)
        ]
        self.returns[done] = 0.0
        if self.league is not None:
            self.league.draw(done, self.rng)
        return out

    def restore_observations(self) -> None:
        """Recompute ``obs`` and ``gstate`` after ``state`` was replaced (a checkpoint)."""
        self.obs = core.observations(self.state, self.cfg)
        self.gstate = core.global_states(self.state, self.cfg)
