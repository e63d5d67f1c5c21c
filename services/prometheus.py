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
    from services.manager import RunManager


class RunsCollector:
    def __init__(self, manager: RunManager) -> None:
        self.manager = manager

    def collect(self) -> Iterator[Metric]:
        m = self.manager
        states = GaugeMetricFamily("swarm_runs", "Runs on record by state", labels=["state"])
        for state, n in m.counts().items():
            states.add_metric([state], n)
        yield states
        rows = m.running()
        win = GaugeMetricFamily(
            "swarm_run_win_rate", "Win rate over the run's window (0-1)", labels=["run", "team"]
        )
        reward = GaugeMetricFamily(
            "swarm_run_mean_reward",
            "Team reward per episode over the window",
            labels=["run", "team"],
        )
        episodes = CounterMetricFamily("swarm_run_episodes", "Episodes finished", labels=["run"])
        steps = CounterMetricFamily("swarm_run_env_steps", "Environment steps", labels=["run"])
        updates = CounterMetricFamily(
            "swarm_run_updates", "Gradient updates of a team's learner", labels=["run", "team"]
        )
        workers = GaugeMetricFamily("swarm_run_workers", "Rollout workers", labels=["run"])
        speed = GaugeMetricFamily(
            "swarm_run_env_steps_per_second", "Environment steps per second", labels=["run"]
        )
        lag = GaugeMetricFamily(
            "swarm_run_policy_lag_versions",
            "Weight versions the workers act behind the learners",
            labels=["run", "quantile"],
        )
        # A league run's pool, one series per member (at most max_members + 1 per run).
        member_weight = GaugeMetricFamily(
            "swarm_league_member_weight",
            "Share of the next battles against a league member (0-1)",
            labels=["run", "member"],
        )
        member_games = GaugeMetricFamily(
            "swarm_league_member_games",
            "Battles played against a league member",
            labels=["run", "member"],
        )
        member_score = GaugeMetricFamily(
            "swarm_league_member_score",
            "The learning team's live score against a league member (wins + draws/2, 0-1)",
            labels=["run", "member"],
        )
        for row in rows:
            rid, p = row["id"], row["progress"]
            for member in (p.get("league") or {}).get("members", []):
                member_weight.add_metric([rid, member["id"]], float(member["weight"]))
                member_games.add_metric([rid, member["id"]], float(member["games"]))
                member_score.add_metric([rid, member["id"]], float(member["score"]))
            latest: dict[str, Any] = m.views.latest(rid)
            for team, rate in (p.get("win_rates") or {}).items():
                win.add_metric([rid, team], float(rate))
            ep = latest.get("episode") or {}
            for team in ("red", "blue"):
                value = ep.get(f"{team}_mean_reward")
                if value is not None:
                    reward.add_metric([rid, team], float(value))
            for team, n in (p.get("updates") or {}).items():
                updates.add_metric([rid, team], float(n))
            episodes.add_metric([rid], float(p.get("episodes", 0)))
            steps.add_metric([rid], float(p.get("env_steps", 0)))
            workers.add_metric([rid], float(p.get("workers", 0)))
            tp = latest.get("throughput") or {}
            if tp.get("env_steps_per_s") is not None:
                speed.add_metric([rid], float(tp["env_steps_per_s"]))
            for q, key in (("0.5", "p50"), ("0.95", "p95")):
                v = (p.get("policy_lag") or {}).get(key)
                if v is not None:
                    lag.add_metric([rid, q], float(v))
        yield from (win, reward, episodes, steps, updates, workers, speed, lag)
        yield from (member_weight, member_games, member_score)


def exposition(manager: RunManager) -> tuple[bytes, str]:
    registry = CollectorRegistry(auto_describe=False)
    registry.register(RunsCollector(manager))  # type: ignore[arg-type]
    return generate_latest(registry), CONTENT_TYPE_LATEST
