"""The single-process trainer: B battles stepped together, both teams' learners, no Ray.

    trainer = LocalTrainer(run_config, out_dir)
    result = trainer.train()

Each loop iteration: both teams act on their observations (learners explore), the batched
core steps every battle, the data goes where each learner learns from (``learns_from``):

* off-policy learners (MADDPG, MASAC): the joint transitions of the step go to the replay
  (with a one-step delay, so that each carries the joint action of the next step for critics
  that condition on the opponents' next actions), and each learner runs its learning rounds
  when its cadence says so;
* on-policy learners (MAPPO, IPPO): the step goes to the team's segment, and each time a
  segment of ``segment_steps`` steps is complete the learner runs one update on it.

Finished episodes, checkpoints, resume, the figures and the result are the run loop's
(``agents.run_loop.RunBook``), shared with the Ray coordinator.  The distributed system
wraps the same pieces.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from agents import checkpoint
from agents.league import League, event_text, take_snapshot
from agents.learner import TrainingDiverged
from agents.metrics import EpisodeLog, EpisodeRecord
from agents.replay import ReplayBuffer
from agents.rollout import TEAMS, BattleRunner, EpisodeResult
from agents.run_config import RunConfig
from agents.run_loop import RESUMABLE, RunBook, RunResult, check_resumable, write_config
from agents.teams import Controller, build_controller, league_controller, team_seed
from envs import core

__all__ = ["RESUMABLE", "LocalTrainer", "TrainResult", "check_resumable", "write_config"]

TrainResult = RunResult  # the one result type of a run (agents.run_loop)


class LocalTrainer:
    def __init__(
        self, run: RunConfig, out_dir: str | Path | None = None, *, device: Any = None
    ) -> None:
        self.run = run
        self.cfg = run.scenario
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.book = RunBook(run, self.out_dir)
        tb = core.tables(self.cfg)
        self.replay_teams = run.teams_learning_from("replay")
        self.buffer: ReplayBuffer | None = None
        if self.replay_teams:
            self.buffer = ReplayBuffer(
                run.replay.capacity,
                self.cfg.n_agents,
                tb.obs_dim,
                tb.state_dim,
                prioritized=run.replay.prioritized,
                alpha=run.replay.alpha,
                beta=run.replay.beta,
                seed=run.seed + 2,
                teacher=run.teacher_actions,
            )
        self.teams: dict[str, Controller] = {}
        self.league: League | None = None
        for team in TEAMS:
            if team == "blue" and run.league is not None:
                self.league = League(run.league)
                blue = league_controller(
                    run.league, self.cfg, self.teams["red"], run.n_battles, device
                )
                blue.league.sync(self.league.probabilities(), self.league.playable)
                self.teams[team] = blue
                continue
            self.teams[team] = build_controller(
                run.team(team), self.cfg, team, seed=team_seed(run.seed, team), device=device
            )
        self.runner = BattleRunner(
            self.cfg,
            self.teams,
            run.n_battles,
            reset_rng=np.random.default_rng([run.seed, 1]),
            act_rng=np.random.default_rng(run.seed),
            record_transitions=bool(self.replay_teams),
            segment_steps=run.segment_steps,
        )
        self.since_round = {t: 0 for t in TEAMS}

    # -- what the run loop keeps (agents.run_loop.RunBook) -----------------------------
    @property
    def log(self) -> EpisodeLog:
        return self.book.log

    @property
    def episodes(self) -> int:
        return self.book.episodes

    @property
    def history(self) -> list[EpisodeRecord]:
        return self.book.log.history

    @property
    def env_steps(self) -> int:
        return self.book.env_steps

    @property
    def last_metrics(self) -> dict[str, dict[str, float]]:
        return self.book.last_metrics

    @property
    def stopped_reason(self) -> str | None:
        return self.book.stopped_reason

    # -- the loop ---------------------------------------------------------------------
    def train(
        self,
        *,
        on_episode: Callable[[LocalTrainer], None] | None = None,
        stop_at: int | None = None,
    ) -> RunResult:
        """Run until ``run.episodes`` (or ``stop_at``) episodes have finished."""
        target = self.run.episodes if stop_at is None else min(stop_at, self.run.episodes)
        self.book.begin()
        while self.episodes < target and self.stopped_reason is None:
            finished = self.collect()
            try:
                self.learn()
            except TrainingDiverged as exc:
                self.book.stop(f"diverged: {exc}")
            if finished and on_episode is not None:
                on_episode(self)
            if self.book.checkpoint_due():
                self.save_checkpoint()
        result = self.result()
        if self.out_dir is not None:
            self.save_checkpoint()
            self.book.finish(result)
        return result

    def collect(self) -> int:
        """Step every battle once; returns how many episodes finished."""
        transitions, finished = self.runner.step(explore=True)
        if transitions is not None and self.buffer is not None:
            self.buffer.add(transitions)
        self.book.add_steps(self.run.n_battles)
        for c in self.teams.values():
            if c.learner is not None:
                c.learner.observe_env_steps(self.run.n_battles)
            c.follow_run(self.env_steps)
        recorded = [self.book.add_episode(ep) for ep in finished]
        if self.league is not None and finished:
            self._follow_league([ep for ep, r in zip(finished, recorded, strict=True) if r])
        return sum(r is not None for r in recorded)

    def _follow_league(self, finished: list[EpisodeResult]) -> None:
        """Count the battles of the run against each member, take a snapshot when one is
        due, drop members whose files vanished, and hand the new weights to the player."""
        league = self.league
        assert league is not None
        for ep in finished:
            league.record(ep.opponent, ep.red_outcome)
        self.book.events.extend(event_text(e) for e in league.check_files(self.episodes))
        if league.snapshot_due(self.episodes):
            red = self.teams["red"].learner
            assert red is not None
            build = self.teams["blue"].league.build
            events = take_snapshot(league, self.episodes, red.get_weights(), build, self.cfg)
            self.book.events.extend(event_text(e) for e in events)
        self.teams["blue"].league.sync(league.probabilities(), league.playable)

    def learn(self) -> None:
        for segment in self.runner.take_segments():
            learner = self.teams[segment.team].on_policy
            assert learner is not None
            self.last_metrics[segment.team] = learner.learn([segment])
        for team in self.replay_teams:
            self._learn_from_replay(team)

    def _learn_from_replay(self, team: str) -> None:
        from agents.offpolicy import OffPolicyLearner

        learner, buffer = self.teams[team].learner, self.buffer
        assert isinstance(learner, OffPolicyLearner) and buffer is not None
        lc = learner.config
        self.since_round[team] += self.run.n_battles
        while (
            self.since_round[team] >= lc.update_every
            and self.env_steps >= lc.warmup_steps
            and len(buffer) >= lc.batch_size
        ):
            self.since_round[team] -= lc.update_every
            for _ in range(lc.updates_per_round):
                sample = buffer.sample(lc.batch_size)
                self.last_metrics[team] = learner.update(sample)
                if buffer.prioritized and learner.last_td_errors is not None:
                    buffer.update_priorities(sample["indices"], learner.last_td_errors + 1e-6)
        if self.env_steps < lc.warmup_steps:
            self.since_round[team] = 0

    # -- results, checkpoints -----------------------------------------------------------
    def result(self) -> RunResult:
        return self.book.result({t: c.learner.updates for t, c in self.teams.items() if c.learner})

    def _checkpoint_parts(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """Each team's learner state, and what this driver adds for an exact resume."""
        runner = self.runner
        extra: dict[str, Any] = {
            "rng": checkpoint.pack_rng(runner.rng),
            "battles": checkpoint.pack_state(runner.state),
            "returns": checkpoint.pack_array(runner.returns),
            "pending": checkpoint.pack_arrays(runner.pending) if runner.pending else None,
            "since_round": dict(self.since_round),
            # Segments in progress: the resumed run continues them.
            "segments": {
                t: checkpoint.pack_arrays(r.state_dict()) for t, r in runner.recorders.items()
            },
        }
        if self.league is not None:  # the pool, its results and each battle's opponent
            extra["league"] = self.league.state_dict()
            extra["league_battles"] = json.dumps(self.teams["blue"].league.state_dict())
        if self.run.checkpoint_replay and self.buffer is not None:
            extra["replay"] = checkpoint.pack_arrays(_replay_arrays(self.buffer))
            extra["replay_meta"] = json.dumps(_replay_meta(self.buffer))
        teams = {t: (c.learner.state_dict() if c.learner else None) for t, c in self.teams.items()}
        return teams, extra

    def checkpoint_payload(self) -> dict[str, Any]:
        return self.book.payload(*self._checkpoint_parts())

    def save_checkpoint(self) -> Path:
        return self.book.save(*self._checkpoint_parts())

    def restore(self, payload: dict[str, Any]) -> None:
        """Continue exactly where a checkpoint of the same run left off.

        The run configuration must be the checkpoint's, except ``RESUMABLE`` fields
        (``episodes`` may grow).
        """
        states = self.book.restore(payload)
        for t, c in self.teams.items():
            if c.learner is not None:
                c.learner.load_state_dict(states[t])
        for c in self.teams.values():
            c.follow_run(self.env_steps)
        runner = self.runner
        runner.rng = checkpoint.unpack_rng(payload["rng"])
        runner.state = checkpoint.unpack_state(payload["battles"])
        runner.restore_observations()
        runner.returns = checkpoint.unpack_array(payload["returns"])
        pending = payload["pending"]
        runner.pending = checkpoint.unpack_arrays(pending) if pending else None
        for t, packed in payload.get("segments", {}).items():
            runner.recorders[t].load_state_dict(checkpoint.unpack_arrays(packed))
        self.since_round = dict(payload["since_round"])
        if self.league is not None:
            self.league.load_state_dict(payload["league"])
            player = self.teams["blue"].league
            player.load_state_dict(json.loads(payload["league_battles"]), self.league.playable)
            player.sync(self.league.probabilities(), self.league.playable)
        if "replay" in payload and self.buffer is not None:
            state = checkpoint.unpack_arrays(payload["replay"])
            state.update({k: np.array(v) for k, v in json.loads(payload["replay_meta"]).items()})
            self.buffer.load_state_dict(state)


def _replay_arrays(buffer: ReplayBuffer) -> dict[str, np.ndarray]:
    return {k: v for k, v in buffer.state_dict().items() if v.dtype.kind != "U"}


def _replay_meta(buffer: ReplayBuffer) -> dict[str, str]:
    """The buffer's string entries (its generator state), which tensors cannot carry."""
    return {k: str(v) for k, v in buffer.state_dict().items() if v.dtype.kind == "U"}
