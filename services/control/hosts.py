"""The run hosts as the control plane finds and suspends them on Ray (no state of its own).

A running run's host is a detached actor named ``run-<id>-<generation>`` in the service's
namespace, so any replica of the control plane can find it by name: the poller after a
restart or a takeover, and a replica that does not poll when a user stops or scales a run.
"""

from __future__ import annotations

import logging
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
