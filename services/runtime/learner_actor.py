"""A learner actor: one team's learner, fed by the replay shards or by trajectory segments.

Off-policy (MADDPG, MASAC): ``train(n, env_steps)`` runs ``n`` gradient updates and
publishes the actors' weights once, as a new version (one ``ray.put``; workers fetch it by
reference).  Sampling never stalls an update while data is flowing: ``prefetch`` sample
requests per shard stay in flight, so the next batch is already on its way while the current
one trains, and each update takes the batch of whichever shard answered first.

On-policy (MAPPO, IPPO): ``learn_segments(segments, env_steps)`` fetches the segments the
coordinator queued (references the rollout workers put in the object store), drops those
collected with weights more than ``max_policy_lag`` versions behind its own and those lost
with a dead worker, runs one PPO update on the rest and publishes the new weights (actors and
value network: workers estimate values as they act) as the next version.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from typing import Any

import numpy as np

from agents.run_config import RunConfig
from agents.teams import make_learner, team_seed, team_spec
from services.runtime.messages import LearnerPlacement, LearnerResult

logger = logging.getLogger(__name__)


class LearnerActor:
    """One team's learner on Ray: updates from the replay or from segments, publishes weights."""

    def __init__(
        self,
        run_json: str,
        team: str,
        shards: list[Any],
        *,
        state: dict[str, Any] | None = None,
        version: int = 0,
        device: str = "cpu",
        threads: int = 1,
    ) -> None:
        import torch

        torch.set_num_threads(max(1, threads))
        self.device_note: str | None = None
        if device.startswith("cuda") and not torch.cuda.is_available():
            # Ray gave this actor a GPU slot, but its process sees no CUDA device (a cluster
            # that advertises GPUs it does not have, or a CPU-only torch): train on the CPU
            # and say so, rather than fail the run.
            self.device_note = (
                f"given a GPU by Ray (ids {_gpu_ids()}) but torch sees no CUDA device "
                f"(torch {torch.__version__}); training on the CPU"
            )
            device = "cpu"
        run = RunConfig.model_validate_json(run_json)
        tc = run.team(team)
        cfg = tc.config  # type: ignore[union-attr]
        self.team = team
        self.learner = make_learner(
            cfg,
            team_spec(run.scenario, team),
            seed=team_seed(run.seed, team),
            device=device,
        )
        if state is not None:
            self.learner.load_state_dict(state)
        self.batch_size = getattr(cfg, "batch_size", 0)  # off-policy: replay batches
        self.prioritized = run.replay.prioritized
        self.shards = shards
        self.prefetch = run.distributed.prefetch
        self.version = version
        self.inflight: deque[tuple[int, Any]] = deque()
        self.started = False
        self.dead_shards: set[int] = set()
        self.closed = False
        self.wait_s = 0.0
        self.update_s = 0.0
        # Restored from a checkpoint (a resume, or a restart after this actor died): publish
        # the restored weights at once as the next version, so that the workers act with the
        # policy this learner holds (an on-policy learner drops the segments of any other).
        self.published: list[Any] | None = None
        if state is not None:
            import ray

            self.version += 1
            self.published = [ray.put(self.learner.get_weights())]

    def _request(self, shard: int) -> None:
        ref = self.shards[shard].sample.remote(self.team, self.batch_size)
        self.inflight.append((shard, ref))

    def set_shards(self, shards: list[Any]) -> None:
        """Replace shards that died: requests to the old handles are dropped, new ones made."""
        changed = {
            k for k, (old, new) in enumerate(zip(self.shards, shards, strict=True)) if old != new
        }
        self.shards = list(shards)
        self.dead_shards -= changed
        self.inflight = deque((k, r) for k, r in self.inflight if k not in changed)
        for k in sorted(changed):
            for _ in range(self.prefetch):
                self._request(k)

    def _next_sample(self) -> tuple[int, dict[str, np.ndarray] | None]:
        """The next batch from whichever shard answers first; ``(-1, None)`` if none is alive."""
        import ray

        if not self.inflight and not self.started:
            self.started = True
            for shard in range(len(self.shards)):
                for _ in range(self.prefetch):
                    self._request(shard)
        while self.inflight:
            refs = [r for _, r in self.inflight]
            t0 = time.perf_counter()
            ready, _ = ray.wait(refs, num_returns=1)
            self.wait_s += time.perf_counter() - t0
            k = refs.index(ready[0])
            shard, ref = self.inflight[k]
            del self.inflight[k]
            try:
                sample = ray.get(ref)
            except ray.exceptions.RayActorError:
                # The shard died: forget its requests; the coordinator replaces it.
                self.dead_shards.add(shard)
                self.inflight = deque((j, r) for j, r in self.inflight if j != shard)
                continue
            break
        else:
            return -1, None
        if sample is not None:
            self._request(shard)
            # Arrays from the object store are read-only; torch wants to own writable memory.
            sample = {k: np.require(v, requirements="W") for k, v in sample.items()}
        return shard, sample

    def train(
        self,
        n_updates: int,
        env_steps: int,
        include_state: bool = False,
        shards: list[Any] | None = None,
    ) -> LearnerResult:
        """``n_updates`` updates, then one new weight version; stops early if the replay closed
        or every shard it samples from died (``dead_shards`` names them; the next call brings
        their replacements in ``shards``)."""
        import ray

        from agents.offpolicy import OffPolicyLearner

        learner = self.learner
        assert isinstance(learner, OffPolicyLearner)
        if shards is not None:
            self.set_shards(shards)
        learner.env_steps = env_steps
        metrics: dict[str, float] = {}
        done = 0
        for _ in range(n_updates):
            shard, sample = self._next_sample()
            if shard < 0:
                break  # no live shard left: back to the coordinator for replacements
            if sample is None:
                self.closed = True
                break
            t0 = time.perf_counter()
            metrics = learner.update(sample)  # TrainingDiverged reaches the coordinator
            self.update_s += time.perf_counter() - t0
            done += 1
            td = learner.last_td_errors
            if self.prioritized and td is not None:
                self.shards[shard].update_priorities.remote(sample["indices"], td + 1e-6)
        version: int | None = None
        weights: list[Any] | None = None
        if done:
            self.version += 1
            version, weights = self.version, [ray.put(learner.get_weights())]
        return LearnerResult(
            team=self.team,
            updates=learner.updates,
            done=done,
            metrics=metrics,
            wait_s=self.wait_s,
            update_s=self.update_s,
            closed=self.closed,
            dead_shards=sorted(self.dead_shards),
            version=version,
            weights=weights,
            state=self.state_dict() if include_state else None,
        )

    def learn_segments(
        self, segments: list[tuple[int, list[Any]]], env_steps: int, include_state: bool = False
    ) -> LearnerResult:
        """One update on the queued segments ``(version, [ref])`` (none: only the state, for
        a checkpoint), then one new weight version."""
        import ray

        from agents.ppo import PPOLearner

        learner = self.learner
        assert isinstance(learner, PPOLearner)
        learner.env_steps = env_steps
        fresh, lags, stale, lost = [], [], 0, 0
        t0 = time.perf_counter()
        for behaviour, refs in segments:
            lag = self.version - int(behaviour)
            if lag > learner.config.max_policy_lag:
                stale += 1
                continue
            try:
                fresh.append(ray.get(refs[0]))
            except (ray.exceptions.ObjectLostError, ray.exceptions.RayActorError) as exc:
                # The worker that owned it died before we fetched it: the data is gone (the
                # coordinator replaces the worker); the update goes on without it.
                logger.info("team %s: segment of version %s lost (%s)", self.team, behaviour, exc)
                lost += 1
                continue
            lags.append(lag)
        self.wait_s += time.perf_counter() - t0
        metrics: dict[str, float] = {}
        if fresh:
            t0 = time.perf_counter()
            metrics = learner.learn(fresh)  # TrainingDiverged reaches the coordinator
            self.update_s += time.perf_counter() - t0
        version: int | None = None
        weights: list[Any] | None = None
        if fresh:
            self.version += 1
            version, weights = self.version, [ray.put(learner.get_weights())]
        return LearnerResult(
            team=self.team,
            updates=learner.updates,
            done=int(bool(fresh)),
            metrics=metrics,
            wait_s=self.wait_s,
            update_s=self.update_s,
            version=version,
            weights=weights,
            state=self.state_dict() if include_state else None,
            consumed=len(fresh),
            stale=stale,
            lost=lost,
            lags=lags,
        )

    def state_dict(self) -> dict[str, Any]:
        """The learner's full state, every tensor on the CPU (the coordinator may have no GPU)."""
        return _to_cpu(self.learner.state_dict())

    def where(self) -> LearnerPlacement:
        """Where the learner runs: node, process, device, GPUs, and its weights."""
        import os

        import ray

        notes = (self.device_note, self.learner.precision_note)
        return LearnerPlacement(
            node_id=ray.get_runtime_context().get_node_id(),
            pid=os.getpid(),
            version=self.version,
            published=self.published,
            gpu_ids=_gpu_ids(),
            device=str(self.learner.device),
            note="; ".join(n for n in notes if n) or None,
        )


def _gpu_ids() -> list[str]:
    """The GPUs Ray assigned to this actor (empty where it asked for none)."""
    import ray

    return [str(g) for g in ray.get_gpu_ids()]


def _to_cpu(obj: Any) -> Any:
    import torch

    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_to_cpu(v) for v in obj)
    return obj
