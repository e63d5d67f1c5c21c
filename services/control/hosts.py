"""The run hosts as the control plane launches, finds and suspends them on Ray, and the
table of those this replica drives.

A running run's host is a detached actor named ``run-<id>-<generation>`` in the service's
namespace, so any replica of the control plane can find it by name: the poller after a
restart or a takeover, and a replica that does not poll when a user stops or scales a run.
``HostTable`` holds the hosts the polling replica drives, with the Ray CPUs each reserves
(what admission counts), behind one lock.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any

from services.runtime.ray_runtime import NAMESPACE

logger = logging.getLogger(__name__)


def host_name(run_id: str, generation: int) -> str:
    """The Ray name of a run's host of one generation."""
    return f"run-{run_id}-{generation}"


def launch_host(run_id: str, generation: int, run_json: str, out_dir: Path, resume: bool) -> Any:
    """Start a run's host of one generation: detached, named, on this node (it writes the
    run folder, and downloads read it here)."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    from services.runtime.run_host import RunHost

    here = ray.get_runtime_context().get_node_id()
    return (
        ray.remote(RunHost)
        .options(
            name=host_name(run_id, generation),
            namespace=NAMESPACE,
            lifetime="detached",
            num_cpus=0,
            max_concurrency=16,
            scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False),
        )
        .remote(run_json, str(out_dir), resume)
    )


def find_host(run_id: str, generation: int) -> Any | None:
    """The live host of a run's generation, or None (gone, or never started)."""
    import ray

    try:
        host = ray.get_actor(host_name(run_id, generation), namespace=NAMESPACE)
        ray.get(host.where.remote(), timeout=30)
    except (ValueError, ray.exceptions.RayError):
        return None
    return host


def suspend_all(hosts: dict[str, Any], timeout: float) -> None:
    """Ask every host for a final checkpoint and wait for them (the embedded Ray ends with
    the process); a host that does not confirm is resumed from its last checkpoint."""
    import ray

    try:
        ray.get([h.suspend.remote() for h in hosts.values()], timeout=30)
        ray.get([h.wait.remote(timeout) for h in hosts.values()], timeout=timeout + 30)
    except ray.exceptions.RayError as exc:  # what it left is resumed from its checkpoint
        logger.warning(
            "shutdown: not every run confirmed its final checkpoint (%s: %s)",
            type(exc).__name__,
            exc,
        )


class HostTable:
    """Run id -> the host this replica drives and the Ray CPUs its run reserves."""

    def __init__(self) -> None:
        self._hosts: dict[str, Any] = {}
        self._needs: dict[str, float] = {}
        self._lock = threading.Lock()

    def add(self, run_id: str, host: Any, need: float) -> None:
        """Drive ``host`` for the run, which reserves ``need`` CPUs."""
        with self._lock:
            self._hosts[run_id] = host
            self._needs[run_id] = need

    def get(self, run_id: str) -> Any | None:
        """The run's host (None: this replica does not drive it)."""
        with self._lock:
            return self._hosts.get(run_id)

    def reserve(self, run_id: str, need: float) -> None:
        """The run now reserves ``need`` CPUs (it was scaled)."""
        with self._lock:
            if run_id in self._hosts:
                self._needs[run_id] = need

    def pop(self, run_id: str) -> Any | None:
        """Stop driving the run; its host, if it had one."""
        with self._lock:
            self._needs.pop(run_id, None)
            return self._hosts.pop(run_id, None)

    def drop(self, run_id: str, kill: bool = False) -> None:
        """Stop driving the run; with ``kill``, end its host's process too."""
        import ray

        host = self.pop(run_id)
        if kill and host is not None:
            try:
                ray.kill(host)
            except Exception as exc:  # noqa: BLE001 - already gone: nothing left to end
                logger.debug("run %s: its host was already gone (%r)", run_id, exc)

    def clear(self) -> None:
        """Let go of every host (a replica that lost the poll lease, or takes it over)."""
        with self._lock:
            self._hosts.clear()
            self._needs.clear()

    def all(self) -> dict[str, Any]:
        """Run id -> host, a copy."""
        with self._lock:
            return dict(self._hosts)

    def reserved(self, besides: str | None = None) -> float:
        """The CPUs the driven runs reserve, all or all but the run ``besides``."""
        with self._lock:
            return sum(v for k, v in self._needs.items() if k != besides)

    def __len__(self) -> int:
        with self._lock:
            return len(self._hosts)
