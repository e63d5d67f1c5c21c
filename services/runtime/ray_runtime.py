"""Where Ray runs: an embedded local instance by default, an existing cluster with RAY_ADDRESS.

ensure_ray()          # no RAY_ADDRESS: start a local Ray in this process (no dashboard)
RAY_ADDRESS=auto ...  # join the cluster this machine belongs to (``ray start``)
RAY_ADDRESS=ray://head:10001 ...  # a remote cluster through Ray Client
"""

from __future__ import annotations

import os
from typing import Any

NAMESPACE = "uav-swarm"


def ensure_ray(address: str | None = None, **init_kwargs: Any) -> dict[str, float]:
    """Connect to (or start) Ray once per process; returns the cluster's total resources."""
    import ray

    if not ray.is_initialized():
        address = address if address is not None else os.environ.get("RAY_ADDRESS") or None
        if address is None:
            init_kwargs.setdefault("include_dashboard", False)
        ray.init(
            address=address,
            namespace=NAMESPACE,
            log_to_driver=init_kwargs.pop("log_to_driver", False),
            **init_kwargs,
        )
    return {k: float(v) for k, v in ray.cluster_resources().items()}


def cluster_cpus() -> float:
    """CPUs of the Ray cluster this process is connected to."""
    import ray

    return float(ray.cluster_resources().get("CPU", 0.0))


def cluster_gpus() -> float:
    """GPUs of the Ray cluster this process is connected to."""
    import ray

    return float(ray.cluster_resources().get("GPU", 0.0))
