"""The single-process trainer: B battles stepped together, both teams' learners, one replay.

    trainer = LocalTrainer(run_config, out_dir)
    result = trainer.train()

Each loop iteration: both teams act on their observations (learners with exploration),
the batched core steps every battle, the joint transitions of the step go to the replay
(with a one-step delay, so that each carries the joint action of the next step for critics
that condition on the opponents' next actions), finished episodes are recorded, and each
learner runs its learning rounds when its cadence says so.  No Ray: the distributed system
wraps the same pieces.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents import checkpoint
from agents.learner import TrainingDiverged
from agents.metrics import EpisodeLog, EpisodeRecord
from agents.plots import run_figures
from agents.replay import ReplayBuffer
from agents.rollout import TEAMS, BattleRunner
from agents.run_config import RunConfig
from agents.teams import Controller, build_controller, team_seed
from envs import core


@dataclass
class TrainResult:
    episodes: int
    env_steps: int
    updates: dict[str, int]
    win_rates: dict[str, float]
    stopped_reason: str | None = None
    history: list[EpisodeRecord] = field(default_factory=list)


# Fields a resumed run may change: a run can be extended, or resumed with more workers.
RESUMABLE = ("episodes", "distributed", "keep_checkpoints", "keep_checkpoint_every")


class LocalTrainer:
    def __init__(
        self, run: RunConfig, out_dir: str | Path | None = None, *, device: Any = None
    ) -> None:
        self.run = run
        self.cfg = run.scenario
        self.out_dir = Path(out_dir) if out_dir is not None else None
        tb = core.tables(self.cfg)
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
        self.teams: dict[str, Controller] = {
            team: build_controller(
                run.team(team), self.cfg, team, seed=team_seed(run.seed, team), device=device
            )
            for team in TEAMS
        }
        self.runner = BattleRunner(
            self.cfg,
            self.teams,
            run.n_battles,
            reset_rng=np.random.default_rng([run.seed, 1]),
            act_rng=np.random.default_rng(run.seed),
        )
        self.env_steps = 0
        self.since_round = {t: 0 for t in TEAMS}
        self.log = EpisodeLog(run.episodes, run.metrics_window, self.out_dir)
        self.last_metrics: dict[str, dict[str, float]] = {t: {} for t in TEAMS}
        self.stopped_reason: str | None = None

    @property
    def episodes(self) -> int:
        return self.log.episodes

    @property
    def history(self) -> list[EpisodeRecord]:
        return self.log.history

    # -- the loop ---------------------------------------------------------------------
    def train(
        self,
        *,
        on_episode: Callable[[LocalTrainer], None] | None = None,
        stop_at: int | None = None,
    ) -> TrainResult:
        """Run until ``run.episodes`` (or ``stop_at``) episodes have finished."""
        target = self.run.episodes if stop_at is None else min(stop_at, self.run.episodes)
        if self.out_dir is not None:
            write_config(self.out_dir, self.run)
        next_ckpt = self._next_checkpoint()
        while self.episodes < target and self.stopped_reason is None:
            finished = self.collect()
            try:
                self.learn()
            except TrainingDiverged as exc:
                self.stopped_reason = f"diverged: {exc}"
            if finished and on_episode is not None:
                on_episode(self)
            if next_ckpt is not None and self.episodes >= next_ckpt and self.out_dir:
                self.save_checkpoint()
                next_ckpt = self._next_checkpoint()
        if self.out_dir is not None:
            self.save_checkpoint()
            if self.history:
                run_figures(self.out_dir, title=self.run.name)
        return self.result()

    def _next_checkpoint(self) -> int | None:
        every = self.run.checkpoint_every
        return None if every == 0 else (self.episodes // every + 1) * every

    def collect(self) -> int:
        """Step every battle once; returns how many episodes finished."""
        transitions, finished = self.runner.step(explore=True)
        if transitions is not None:
            self.buffer.add(transitions)
        self.env_steps += self.run.n_battles
        for c in self.teams.values():
            if c.learner is not None:
                c.learner.observe_env_steps(self.run.n_battles)
            c.follow_run(self.env_steps)
        recorded = [self.log.add(ep, self.env_steps, self.last_metrics) for ep in finished]
        return sum(r is not None for r in recorded)

    def learn(self) -> None:
        for team, c in self.teams.items():
            if c.learner is None:
                continue
            lc = c.learner.config
            self.since_round[team] += self.run.n_battles
            while (
                self.since_round[team] >= lc.update_every
                and self.env_steps >= lc.warmup_steps
                and len(self.buffer) >= lc.batch_size
            ):
                self.since_round[team] -= lc.update_every
                for _ in range(lc.updates_per_round):
                    sample = self.buffer.sample(lc.batch_size)
                    self.last_metrics[team] = c.learner.update(sample)
                    if self.buffer.prioritized and c.learner.last_td_errors is not None:
                        self.buffer.update_priorities(
                            sample["indices"], c.learner.last_td_errors + 1e-6
                        )
            if self.env_steps < lc.warmup_steps:
                self.since_round[team] = 0

    # -- results, files, checkpoints ----------------------------------------------------
    def result(self) -> TrainResult:
        rates = self.log.rates()
        return TrainResult(
            episodes=self.episodes,
            env_steps=self.env_steps,
            updates={t: c.learner.updates for t, c in self.teams.items() if c.learner},
            win_rates=rates,
            stopped_reason=self.stopped_reason,
            history=self.history,
        )

    def checkpoint_payload(self) -> dict[str, Any]:
        payload: dict[str, Any] = {
            "run_config": json.dumps(self.run.model_dump(mode="json")),
            "episodes": self.episodes,
            "env_steps": self.env_steps,
            "teams": {
                t: (c.learner.state_dict() if c.learner else None) for t, c in self.teams.items()
            },
            "rng": checkpoint.pack_rng(self.runner.rng),
            "battles": checkpoint.pack_state(self.runner.state),
            "returns": checkpoint.pack_array(self.runner.returns),
            "pending": checkpoint.pack_arrays(self.runner.pending) if self.runner.pending else None,
            "since_round": dict(self.since_round),
            "recent": [list(x) for x in self.log.recent],
            "history": json.dumps([asdict(r) for r in self.history]),
            "last_metrics": json.dumps(self.last_metrics),
        }
        if self.run.checkpoint_replay:
            payload["replay"] = checkpoint.pack_arrays(_replay_arrays(self.buffer))
            payload["replay_meta"] = json.dumps(_replay_meta(self.buffer))
        return payload

    def save_checkpoint(self) -> Path:
        assert self.out_dir is not None
        path = self.out_dir / "checkpoints" / f"ckpt-{self.episodes:08d}.pt"
        checkpoint.save(self.checkpoint_payload(), path)
        checkpoint.prune(path.parent, self.run.keep_checkpoints, self.run.keep_checkpoint_every)
        return path

    def restore(self, payload: dict[str, Any]) -> None:
        """Continue exactly where a checkpoint of the same run left off.

        The run configuration must be the checkpoint's, except ``episodes``, which may grow.
        """
        check_resumable(payload, self.run)
        for t, c in self.teams.items():
            if c.learner is not None:
                c.learner.load_state_dict(payload["teams"][t])
        self.env_steps = int(payload["env_steps"])
        for c in self.teams.values():
            c.follow_run(self.env_steps)
        runner = self.runner
        runner.rng = checkpoint.unpack_rng(payload["rng"])
        runner.state = checkpoint.unpack_state(payload["battles"])
        runner.restore_observations()
        runner.returns = checkpoint.unpack_array(payload["returns"])
        pending = payload["pending"]
        runner.pending = checkpoint.unpack_arrays(pending) if pending else None
        self.since_round = dict(payload["since_round"])
        history = [EpisodeRecord(**r) for r in json.loads(payload["history"])]
        assert len(history) == int(payload["episodes"])
        self.log.restore(history, (tuple(x) for x in payload["recent"]))
        self.last_metrics = json.loads(payload["last_metrics"])
        if "replay" in payload:
            state = checkpoint.unpack_arrays(payload["replay"])
            state.update({k: np.array(v) for k, v in json.loads(payload["replay_meta"]).items()})
            self.buffer.load_state_dict(state)


def check_resumable(payload: dict[str, Any], run: RunConfig) -> None:
    """Refuse a checkpoint of another run; only ``RESUMABLE`` fields may differ.

    The saved configuration is read through today's model first, so a checkpoint written
    before a field was added (with its default) is the same run, not another one.
    """
    saved = json.loads(payload["run_config"])
    try:
        saved = RunConfig.model_validate(saved).model_dump(mode="json")
    except ValueError:
        pass  # compared as written: the fields that differ are named below
    mine = run.model_dump(mode="json")
    diff = sorted(k for k in mine if k not in RESUMABLE and saved.get(k) != mine[k])
    if diff:
        raise ValueError(f"checkpoint is for another run configuration (differs in {diff})")


def write_config(out_dir: Path, run: RunConfig) -> Path:
    """The fully resolved run configuration, ``config.json`` in the run folder."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "config.json"
    path.write_text(json.dumps(run.model_dump(mode="json"), indent=2))
    return path


def _replay_arrays(buffer: ReplayBuffer) -> dict[str, np.ndarray]:
    return {k: v for k, v in buffer.state_dict().items() if v.dtype.kind != "U"}


def _replay_meta(buffer: ReplayBuffer) -> dict[str, str]:
    """The buffer's string entries (its generator state), which tensors cannot carry."""
    return {k: str(v) for k, v in buffer.state_dict().items() if v.dtype.kind == "U"}
