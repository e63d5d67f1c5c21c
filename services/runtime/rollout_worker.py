"""A rollout worker: B battles on the batched core, both teams' actors, chunks to the replay.

The coordinator calls ``rollout(weights, env_steps)`` over and over.  Each call

1. takes any newer weights: ``weights[team] = (version, [ref])`` names the learner's latest
   ``ray.put`` of its actors (the ref travels inside a list, so Ray passes the reference and
   the worker fetches the object only when the version is new to it);
2. steps its battles ``RunConfig.call_steps`` times with exploration: ``steps_per_call``,
   or with an on-policy team exactly one trajectory segment (``segment_steps``), so that a
   segment is played by one weight version;
3. sends the completed joint transitions as one chunk to its replay shard (waiting there while
   the learners are behind the samples-per-insert ratio), for off-policy teams;
4. puts each on-policy team's finished segment into the object store;
5. returns the finished episodes, the steps taken, the weight versions it acted with and the
   segments' references with their versions.

A worker that dies loses its in-flight call: at most one chunk or segment, and the battles
it was in the middle of (never a reported episode); a segment it put and no learner fetched
yet is lost with it (the object store frees what a dead worker owned).  A worker whose
replay shard died reports ``replay_died`` (that chunk is lost with the shard, its episodes
still count) and gets the replacement shard with its next call.
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import numpy as np

from agents.league import League
from agents.rollout import TEAMS, BattleRunner
from agents.run_config import RunConfig
from agents.teams import Controller, build_controller, league_controller, team_seed
from services.runtime.messages import Placement, RolloutResult


def _concat(chunks: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}


class RolloutWorker:
    """Plays the run's battles on Ray with the latest weights; returns episodes and data."""

    def __init__(self, run_json: str, worker_id: int, replay: Any) -> None:
        import torch

        from envs.perf import tune_allocator

        tune_allocator()
        torch.set_num_threads(1)
        run = RunConfig.model_validate_json(run_json)
        self.run = run
        self.worker_id = worker_id
        self.replay = replay
        cfg = run.scenario
        self.teams: dict[str, Controller] = {}
        for t in TEAMS:
            if t == "blue" and run.league is not None:
                # The pool as a fresh book knows it (anchors, frozen members, red itself)
                # until the first call brings the run's.
                blue = league_controller(
                    run.league, cfg, self.teams["red"], run.n_battles, "cpu", check=False
                )
                book = League(run.league)
                blue.league.sync(book.probabilities(), book.playable)
                self.teams[t] = blue
            else:
                self.teams[t] = build_controller(
                    run.team(t), cfg, t, seed=team_seed(run.seed, t), device="cpu"
                )
        self.runner = BattleRunner(
            cfg,
            self.teams,
            run.n_battles,
            reset_rng=np.random.default_rng([run.seed, 1, worker_id]),
            act_rng=np.random.default_rng([run.seed, 2, worker_id]),
            record_transitions=bool(run.teams_learning_from("replay")),
            segment_steps=run.segment_steps,
        )
        self.versions = {t: 0 for t in TEAMS}

    def _put_segments(self) -> dict[str, list[tuple[int, list[Any]]]]:
        """The finished on-policy segments in the object store, with the version that made
        them: team -> [(version, [ref])]."""
        import ray

        segments: dict[str, list[tuple[int, list[Any]]]] = {}
        for seg in self.runner.take_segments():
            version = self.versions[seg.team]
            ref = ray.put(dataclasses.replace(seg, version=version))
            segments.setdefault(seg.team, []).append((version, [ref]))
        return segments

    def _insert(self, chunks: list[dict[str, np.ndarray]]) -> tuple[int, bool]:
        """Send the call's transitions to the replay shard: how many it took, whether it died."""
        import ray

        if not chunks or self.replay is None:
            return 0, False
        chunk = _concat(chunks)
        try:
            return (len(chunk["obs"]) if ray.get(self.replay.insert.remote(chunk)) else 0), False
        except ray.exceptions.RayActorError:
            return 0, True  # the chunk is lost with the shard; episodes still count

    def where(self) -> Placement:
        """The node and process this worker runs in."""
        import ray

        return Placement(ray.get_runtime_context().get_node_id(), os.getpid())

    def _take_weights(self, weights: dict[str, tuple[int, list[Any]]]) -> None:
        import ray

        for team, (version, refs) in weights.items():
            learner = self.teams[team].learner
            if learner is None or not refs or version <= self.versions[team]:
                continue
            try:
                learner.set_weights(ray.get(refs[0]))
            except ray.exceptions.RayError:
                continue  # its learner died before we fetched it; a newer version will come
            self.versions[team] = version

    def _take_league(self, league: dict[str, Any]) -> None:
        """The pool's latest shares; the weights of members new to this worker fetched."""
        import ray

        player = self.teams["blue"].league
        new = {
            m: refs[0]
            for m, refs in league["refs"].items()
            if m not in player.acts and m in league["probs"]
        }
        fetched = dict(zip(new, ray.get(list(new.values())), strict=True)) if new else {}
        player.sync(league["probs"], fetched)

    def rollout(
        self,
        weights: dict[str, tuple[int, list[Any]]],
        env_steps: int,
        replay: Any = None,
        league: dict[str, Any] | None = None,
    ) -> RolloutResult:
        """Step ``steps_per_call`` times and send the chunk to ``replay`` (the shard it was
        given last when None: the coordinator passes a replacement after a shard died).
        ``league``: the pool's shares and snapshot references, where blue is a league."""

        if replay is not None:
            self.replay = replay
        self._take_weights(weights)
        if league is not None:
            self._take_league(league)
        for c in self.teams.values():  # exploration and curricula follow the run
            if c.learner is not None:
                c.learner.env_steps = env_steps
            c.follow_run(env_steps)
        t0 = time.perf_counter()
        before = dict(self.runner.seconds)
        chunks, episodes = [], []
        steps = self.run.call_steps
        for _ in range(steps):
            transitions, finished = self.runner.step(explore=True)
            if transitions is not None:
                chunks.append(transitions)
            episodes.extend(finished)
        step_s = time.perf_counter() - t0
        parts = {f"{k}_s": v - before[k] for k, v in self.runner.seconds.items()}
        t_send = time.perf_counter()
        segments = self._put_segments()
        sent, replay_died = self._insert(chunks)
        parts["transfer_s"] = time.perf_counter() - t_send
        blue_league = self.teams["blue"].league
        return RolloutResult(
            worker=self.worker_id,
            episodes=episodes,
            steps=steps * self.run.n_battles,
            segments=segments,
            transitions=sent,
            replay_died=replay_died,
            versions=dict(self.versions),
            step_s=step_s,
            call_s=time.perf_counter() - t0,
            seconds=parts,
            reported_at=time.time(),
            league_missing=sorted(blue_league.missing) if blue_league is not None else [],
        )
