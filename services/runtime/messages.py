"""What the Ray actors send each other, as dataclasses instead of dicts read back by key.

    RolloutResult   a rollout worker's reply to ``rollout()``: episodes, segments, timings
    LearnerResult   a learner actor's reply to ``train()`` / ``learn_segments()``
    HostStatus      a run's progress, as its host reports it (stored as the run's progress)
    HostReport      a run host's reply to ``poll()``: state, reason, traceback, feed items
    Placement       where an actor runs (its node and process)
    LearnerPlacement  where a learner runs, on which device, and its restored weights

Ray pickles them across processes; the control plane stores ``HostStatus`` and the feed's
payloads as JSON.  A feed item's payload stays a JSON object: it is what the store keeps and
the HTTP API serves (an episode record's fields, a throughput row, a log text).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple


@dataclass(frozen=True)
class RolloutResult:
    """One rollout call of a worker: ``steps`` battle-steps, the episodes they finished."""

    worker: int
    episodes: list[Any]  # agents.metrics.EpisodeRecord, in the order they finished
    steps: int
    # team -> [(behaviour version, [ObjectRef of a Segment])], on-policy teams only
    segments: dict[str, list[tuple[int, list[Any]]]]
    transitions: int  # sent to the replay shard (0: none, or the shard refused them)
    replay_died: bool
    versions: dict[str, int]  # the weight version of each learning team it acted with
    step_s: float
    call_s: float
    seconds: dict[str, float]  # of step_s: inference, scripted, simulation; transfer after
    reported_at: float  # wall clock: when these episodes left the worker
    league_missing: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class LearnerResult:
    """One call of a learner actor: how many updates it made and the new weight version."""

    team: str
    updates: int  # the learner's updates so far
    done: int  # updates made in this call
    metrics: dict[str, float]  # of the last update (empty: none made)
    wait_s: float  # totals since the actor started
    update_s: float
    closed: bool = False  # the replay closed: the run is ending
    dead_shards: list[int] = field(default_factory=list)
    version: int | None = None  # the new weight version (None: no update, no new weights)
    weights: list[Any] | None = None  # [ObjectRef of the weights]
    state: dict[str, Any] | None = None  # the learner's state, when a checkpoint asked for it
    # on-policy: segments consumed, dropped as stale, lost with their worker; their lags
    consumed: int = 0
    stale: int = 0
    lost: int = 0
    lags: list[int] = field(default_factory=list)


@dataclass(frozen=True)
class HostStatus:
    """A run's progress as its host reports it."""

    episodes: int
    target_episodes: int
    env_steps: int
    workers: int
    target_workers: int
    updates: dict[str, int]
    win_rates: dict[str, float]
    versions: dict[str, int]
    policy_lag: dict[str, float | None]
    resumed_at: int
    league: dict[str, Any] | None

    def as_dict(self) -> dict[str, Any]:
        """The status as a JSON-ready dict (what the store and the API keep)."""
        return asdict(self)


class FeedItem(NamedTuple):
    """One numbered item of a host's feed (``services.runtime.run_host``)."""

    seq: int
    kind: str  # episode, throughput, log or league
    payload: dict[str, Any]  # a JSON object: what the store keeps


@dataclass(frozen=True)
class HostReport:
    """A run host's reply to ``poll(after)``."""

    state: str
    reason: str | None
    detail: str | None  # the traceback of an exception that ended the run
    items: list[FeedItem]
    done: bool  # terminal, and nothing left to send
    status: HostStatus


class Placement(NamedTuple):
    """Where an actor runs."""

    node_id: str
    pid: int


@dataclass(frozen=True)
class LearnerPlacement:
    """Where a learner actor runs, on which device, and the weights it restored (if any)."""

    node_id: str
    pid: int
    version: int
    published: list[Any] | None  # [ObjectRef of the restored weights], if restored
    gpu_ids: list[str]
    device: str
    note: str | None  # why it runs where it does (no GPU, a precision it could not use)
