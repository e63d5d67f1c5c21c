"""``GET /metrics`` in the Prometheus text format, built from the runs' latest progress.

Win rates are 0-1 ratios over each run's window, counters end in ``_total``, and labels
name runs and teams only (never episodes), so the number of series stays bounded by the
runs on record.  prometheus_client writes the format (escaping, TYPE/HELP lines).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_LATEST

if TYPE_CHECKING:
    from services.control.manager import RunManager


class RunsCollector:
    """The runs' states and live figures as Prometheus metrics, read at each scrape."""

    def __init__(self, manager: RunManager) -> None:
        self.manager = manager

    def collect(self) -> Iterator[Metric]:
        """The runs per state, then each running run's series (one family per figure)."""
        m = self.manager
        states = GaugeMetricFamily("swarm_runs", "Runs on record by state", labels=["state"])
        for state, n in m.views.counts().items():
            states.add_metric([state], n)
        yield states
        families = _run_families()
        for row in m.views.running():
            _add_run(families, row.id, row.progress, m.views.latest(row.id))
        yield from families.values()


def _run_families() -> dict[str, Metric]:
    """The per-run families, empty, in the order they are exposed."""
    gauge, counter = GaugeMetricFamily, CounterMetricFamily
    run_team, run_member = ["run", "team"], ["run", "member"]
    return {
        "win": gauge("swarm_run_win_rate", "Win rate over the run's window (0-1)", labels=run_team),
        "reward": gauge(
            "swarm_run_mean_reward", "Team reward per episode over the window", labels=run_team
        ),
        "episodes": counter("swarm_run_episodes", "Episodes finished", labels=["run"]),
        "steps": counter("swarm_run_env_steps", "Environment steps", labels=["run"]),
        "updates": counter(
            "swarm_run_updates", "Gradient updates of a team's learner", labels=run_team
        ),
        "workers": gauge("swarm_run_workers", "Rollout workers", labels=["run"]),
        "speed": gauge(
            "swarm_run_env_steps_per_second", "Environment steps per second", labels=["run"]
        ),
        "lag": gauge(
            "swarm_run_policy_lag_versions",
            "Weight versions the workers act behind the learners",
            labels=["run", "quantile"],
        ),
        # A league run's pool, one series per member (at most max_members + 1 per run).
        "member_weight": gauge(
            "swarm_league_member_weight",
            "Share of the next battles against a league member (0-1)",
            labels=run_member,
        ),
        "member_games": gauge(
            "swarm_league_member_games", "Battles played against a league member", labels=run_member
        ),
        "member_score": gauge(
            "swarm_league_member_score",
            "The learning team's live score against a league member (wins + draws/2, 0-1)",
            labels=run_member,
        ),
    }


def _add_run(f: dict[str, Any], rid: str, p: dict[str, Any], latest: dict[str, Any]) -> None:
    """One running run's series: ``p`` its stored progress, ``latest`` its latest records."""
    for member in (p.get("league") or {}).get("members", []):
        f["member_weight"].add_metric([rid, member["id"]], float(member["weight"]))
        f["member_games"].add_metric([rid, member["id"]], float(member["games"]))
        f["member_score"].add_metric([rid, member["id"]], float(member["score"]))
    for team, rate in (p.get("win_rates") or {}).items():
        f["win"].add_metric([rid, team], float(rate))
    ep = latest.get("episode") or {}
    for team in ("red", "blue"):
        value = ep.get(f"{team}_mean_reward")
        if value is not None:
            f["reward"].add_metric([rid, team], float(value))
    for team, n in (p.get("updates") or {}).items():
        f["updates"].add_metric([rid, team], float(n))
    f["episodes"].add_metric([rid], float(p.get("episodes", 0)))
    f["steps"].add_metric([rid], float(p.get("env_steps", 0)))
    f["workers"].add_metric([rid], float(p.get("workers", 0)))
    tp = latest.get("throughput") or {}
    if tp.get("env_steps_per_s") is not None:
        f["speed"].add_metric([rid], float(tp["env_steps_per_s"]))
    for q, key in (("0.5", "p50"), ("0.95", "p95")):
        v = (p.get("policy_lag") or {}).get(key)
        if v is not None:
            f["lag"].add_metric([rid, q], float(v))


def exposition(manager: RunManager) -> tuple[bytes, str]:
    """The Prometheus text exposition of the runs, and its content type."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(RunsCollector(manager))  # type: ignore[arg-type]
    return generate_latest(registry), CONTENT_TYPE_LATEST
