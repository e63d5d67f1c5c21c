"""A run's rollout workers as the coordinator holds them: their actors, ids and counts.

    fleet = WorkerFleet(run, replay, lock)
    slots = fleet.adopt(fleet.spawn(2))       # started together, then registered
    fleet.active()                            # the workers not retiring
    fleet.retire(slot)                        # removed and its process stopped

Worker ids are never reused within a run (they seed each worker's random streams, and a
resumed run continues from ``next_id``); ``episodes_by_worker`` and ``nodes_seen`` keep
every worker the run had, also those that retired or died.  Calling a worker (what it is
handed) is the router's (``services.runtime.router``): it depends on the learners and the
segment queue.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

from agents.run_config import RunConfig
from services.runtime.shards import ReplayShards


@dataclass
class WorkerSlot:
    """A rollout worker of the run: its actor, where it runs, its call in flight."""

    worker_id: int
    handle: Any
    node_id: str
    pid: int
    ref: Any = None  # the call in flight
    retiring: bool = False
    parked: bool = False  # waiting for an on-policy learner to take the queued segments


class WorkerFleet:
    """The run's rollout workers by id; ``lock`` is the coordinator's (observers read)."""

    def __init__(self, run: RunConfig, replay: ReplayShards, lock: threading.Lock) -> None:
        self.run = run
        self.replay = replay
        self.lock = lock
        self.slots: dict[int, WorkerSlot] = {}
        self.next_id = 0
        self.episodes_by_worker: dict[int, int] = {}
        self.nodes_seen: dict[int, str] = {}  # every worker the run started

    def spawn(self, n: int) -> list[tuple[int, Any]]:
        """Create ``n`` worker actors with the next ids (their processes start meanwhile)."""
        import ray

        from services.runtime.rollout_worker import RolloutWorker

        # SPREAD: rollout load goes to every node of a cluster rather than packing the first.
        cls = ray.remote(num_cpus=self.run.distributed.worker_cpus, scheduling_strategy="SPREAD")(
            RolloutWorker
        )
        started = []
        for _ in range(n):
            wid = self.next_id
            self.next_id += 1
            config = self.run.model_dump_json()
            started.append((wid, cls.remote(config, wid, self.replay.of(wid))))
        return started

    def adopt(self, started: list[tuple[int, Any]]) -> list[WorkerSlot]:
        """Wait until the spawned workers answer and register them; their slots, to call."""
        import ray

        if not started:
            return []
        where = ray.get([h.where.remote() for _, h in started], timeout=300)
        slots = []
        for (wid, handle), w in zip(started, where, strict=True):
            slot = WorkerSlot(wid, handle, w.node_id, w.pid)
            with self.lock:
                self.slots[wid] = slot
                self.nodes_seen[wid] = slot.node_id
                self.episodes_by_worker.setdefault(wid, 0)
            slots.append(slot)
        return slots

    def active(self) -> list[WorkerSlot]:
        """The workers that are not retiring."""
        return [w for w in self.slots.values() if not w.retiring]

    def pids(self) -> dict[int, int]:
        """Each active worker's process id."""
        with self.lock:
            return {w.worker_id: w.pid for w in self.active()}

    def count(self, worker_id: int, episodes: int) -> None:
        """Credit ``episodes`` accepted into the run's log to a worker (call with the lock)."""
        self.episodes_by_worker[worker_id] = self.episodes_by_worker.get(worker_id, 0) + episodes

    def remove(self, slot: WorkerSlot) -> None:
        """Forget a worker that died (call with the lock held)."""
        del self.slots[slot.worker_id]

    def retire(self, slot: WorkerSlot) -> None:
        """Remove a worker and stop its process."""
        import ray

        with self.lock:
            del self.slots[slot.worker_id]
        ray.kill(slot.handle)

    def kill_all(self) -> None:
        """Stop every worker's process and forget them (the run's end)."""
        import ray

        for slot in self.slots.values():
            ray.kill(slot.handle)
        self.slots.clear()

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps: the next id and each worker's episodes."""
        return {"next_worker_id": self.next_id, "episodes_by_worker": self.episodes_by_worker}

    def restore(self, state: dict[str, Any]) -> None:
        """Continue the ids and episode counts of a checkpoint's ``state``."""
        self.next_id = int(state.get("next_worker_id", 0))
        self.episodes_by_worker = {
            int(k): int(v) for k, v in state.get("episodes_by_worker", {}).items()
        }
