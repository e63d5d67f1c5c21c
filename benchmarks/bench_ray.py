"""The Ray pipeline's plumbing, each row beside its naive or in-process version in the same run.

Rows (5v5 joint transitions: 10 agents, obs 83, state 101, float32; 3.8 kB each):

* ``rtt``: one Ray actor call round trip (a no-op method).
* ``intake``: transitions/s a replay shard ingests from pushing actors. ``naive``: 256
  transitions per call (the figure the issue quotes); ``ours``: the chunks our workers send
  (``n_battles x steps_per_call``, 16 x 25 = 400 at the presets' settings, and 4096 here for
  larger ``n_battles``); one and two pushers into one shard, and two pushers into two shards.
* ``sampling``: MADDPG updates/s of the paper config (team critics, batch 512, 2x128) fed by
  an in-process ``ReplayBuffer`` against the same learner in a ``LearnerActor`` fed through
  Ray with prefetching, idle and while two pushers insert (no rate limit in these rows).
* ``pipeline``: environment steps/s of the single-process trainer against the Ray pipeline at
  equal settings (paper-maddpg, 16 battles per loop), with 1, 2 and 3 workers; each reports its
  policy lag and the samples-per-insert ratio it held.

    python -m benchmarks.bench_ray [--seconds S] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.replay import field_specs
from agents.run_config import RunConfig, preset
from envs import core
from envs.config import ScenarioConfig

CFG = ScenarioConfig()
TB = core.tables(CFG)
DIMS = {"n_agents": CFG.n_agents, "obs_dim": TB.obs_dim, "state_dim": TB.state_dim}


def chunk(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for name, (shape, dtype) in field_specs(CFG.n_agents, TB.obs_dim, TB.state_dim).items():
        if dtype == np.bool_:
            out[name] = rng.random((n, *shape)) < 0.5
        else:
            out[name] = rng.standard_normal((n, *shape)).astype(np.float32)
    return out


class Pusher:
    """Inserts one prebuilt chunk over and over for ``seconds``; returns transitions sent."""

    def __init__(self, n: int, seed: int) -> None:
        self.data = chunk(n, seed)

    def push(self, shard: Any, seconds: float) -> int:
        import ray

        sent, t_end = 0, time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            ray.get(shard.insert.remote(self.data))
            sent += len(self.data["obs"])
        return sent


class Echo:
    def ping(self) -> int:
        return 0


def _shards(n: int, capacity: int = 200_000) -> list[Any]:
    import ray

    from services.runtime.rate_limit import TeamRate
    from services.runtime.replay_actor import ReplayShard

    cls = ray.remote(num_cpus=0)(ReplayShard)
    free = {"red": TeamRate(spi=1e9, min_size=1, error_buffer=1e18)}  # never limits
    return [cls.options(max_concurrency=1000).remote(capacity, DIMS, free) for _ in range(n)]


def rtt(calls: int = 2000) -> float:
    import ray

    echo: Any = ray.remote(num_cpus=0)(Echo).remote()
    ray.get(echo.ping.remote())
    t0 = time.perf_counter()
    for _ in range(calls):
        ray.get(echo.ping.remote())
    ms = (time.perf_counter() - t0) / calls * 1e3
    ray.kill(echo)
    return ms


def intake(chunk_size: int, pushers: int, n_shards: int, seconds: float) -> float:
    import ray

    shards = _shards(n_shards)
    cls = ray.remote(num_cpus=0)(Pusher)
    actors: list[Any] = [cls.remote(chunk_size, k) for k in range(pushers)]
    ray.get([a.push.remote(shards[k % n_shards], 0.3) for k, a in enumerate(actors)])  # warm
    t0 = time.perf_counter()
    sent = sum(
        ray.get([a.push.remote(shards[k % n_shards], seconds) for k, a in enumerate(actors)])
    )
    rate = sent / (time.perf_counter() - t0)
    for a in [*actors, *shards]:
        ray.kill(a)
    return rate


def _paper_run() -> RunConfig:
    base = preset("paper-maddpg").model_dump(mode="json")
    base["red"]["config"]["critic_input"] = "team"
    base["blue"]["config"]["critic_input"] = "team"
    return RunConfig.model_validate(base)


def sampling(
    seconds: float, progress: Callable[[str], None], transitions: int = 50_000
) -> dict[str, float]:
    """Updates/s in process and through a learner actor, from ``transitions`` stored ones."""
    import ray
    import torch

    from agents.offpolicy import OffPolicyLearner
    from agents.replay import ReplayBuffer
    from agents.run_config import MADDPGTeam
    from agents.teams import make_learner, team_spec
    from services.runtime.learner_actor import LearnerActor

    run = _paper_run()
    torch.set_num_threads(1)
    assert isinstance(run.red, MADDPGTeam)
    learner = make_learner(run.red.config, team_spec(CFG, "red"), seed=0, device="cpu")
    assert isinstance(learner, OffPolicyLearner)
    buf = ReplayBuffer(transitions, CFG.n_agents, TB.obs_dim, TB.state_dim, seed=0)
    buf.add(chunk(transitions))
    for _ in range(3):
        learner.update(buf.sample(512))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        learner.update(buf.sample(512))
        n += 1
    local = n / (time.perf_counter() - t0)
    progress(f"in-process: {local:.1f} updates/s")

    (shard,) = _shards(1, transitions)
    ray.get(shard.insert.remote(chunk(transitions)))
    actor: Any = ray.remote(num_cpus=0)(LearnerActor).remote(
        run.model_dump_json(), "red", [shard], threads=1
    )
    ray.get(actor.train.remote(3, 0))

    def timed() -> float:
        per_call = max(1, int(local * 0.5))
        done, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            done += ray.get(actor.train.remote(per_call, 0)).done
        return done / (time.perf_counter() - t0)

    idle = timed()
    progress(f"through Ray: {idle:.1f} updates/s")
    pushers: list[Any] = [ray.remote(num_cpus=0)(Pusher).remote(400, k) for k in range(2)]
    ray.get([p.__ray_ready__.remote() for p in pushers])  # each has built its chunk
    pushing = [p.push.remote(shard, seconds + 1.5) for p in pushers]  # outlasts timed()
    time.sleep(0.5)
    busy = timed()
    ray.get(pushing)
    progress(f"through Ray, two pushers: {busy:.1f} updates/s")
    for a in [actor, shard, *pushers]:
        ray.kill(a)
    return {"in_process": local, "ray": idle, "ray_pushing": busy}


def pipeline(episodes: int, workers: Sequence[int], progress: Callable[[str], None]) -> list[dict]:
    from agents.trainer import LocalTrainer
    from services.runtime.coordinator import RunCoordinator

    base = preset("paper-maddpg").model_dump(mode="json")
    base.update(episodes=episodes, checkpoint_every=0, n_battles=16)
    from agents.run_config import RunConfig

    rows = []
    run = RunConfig.model_validate(base)
    trainer = LocalTrainer(run)
    t0 = time.perf_counter()
    res = trainer.train()
    wall = time.perf_counter() - t0
    rows.append({"mode": "single process", "env_steps_per_s": res.env_steps / wall, "wall_s": wall})
    progress(f"single process: {rows[-1]['env_steps_per_s']:.0f} env steps/s")
    for w in workers:
        values = json.loads(json.dumps(base))
        values["distributed"] = {"workers": w, "worker_cpus": 0.25, "learner_cpus": 0.25}
        run = RunConfig.model_validate(values)
        c = RunCoordinator(run)
        c.start()  # actor start-up (process spawn, imports) is not timed
        t0 = time.perf_counter()
        r = c.run()
        wall = time.perf_counter() - t0
        rows.append(
            {
                "mode": f"ray, {w} worker{'s' if w > 1 else ''}",
                "env_steps_per_s": r.env_steps / wall,
                "wall_s": wall,
                "policy_lag_p50": r.policy_lag["p50"],
                "policy_lag_p95": r.policy_lag["p95"],
                "spi_held": r.samples_per_insert["red"]["held"],
                "spi_target": r.samples_per_insert["red"]["target"],
            }
        )
        progress(f"{rows[-1]['mode']}: {rows[-1]['env_steps_per_s']:.0f} env steps/s")
    return rows


def run(
    seconds: float = 5.0,
    warmup: float = 1.0,
    *,
    torch_threads: int | None = None,
    progress: Callable[[str], None] = lambda m: None,
    episodes: int = 300,
) -> dict[str, Any]:
    del warmup, torch_threads  # each row warms up itself; actors use one thread each
    from services.runtime.ray_runtime import ensure_ray

    resources = ensure_ray()
    report: dict[str, Any] = {"cpus": resources.get("CPU", 0.0), "rtt_ms": rtt()}
    progress(f"rtt {report['rtt_ms']:.2f} ms")
    rows = []
    for label, size, pushers, shards in (
        ("naive", 256, 1, 1),
        ("naive", 256, 2, 1),
        ("ours", 400, 1, 1),
        ("ours", 4096, 1, 1),
        ("ours", 4096, 2, 1),
        ("ours", 4096, 2, 2),
    ):
        rate = intake(size, pushers, shards, seconds)
        rows.append(
            {"what": label, "chunk": size, "pushers": pushers, "shards": shards, "rate": rate}
        )
        progress(f"intake {label} chunk {size} x{pushers} -> {shards} shard(s): {rate:,.0f}/s")
    report["intake"] = rows
    report["sampling"] = sampling(seconds, progress)
    report["pipeline"] = pipeline(episodes, (1, 2, 3), progress)
    return report


def format_report(r: dict[str, Any]) -> str:
    naive = r["intake"][0]["rate"]
    lines = [
        f"Ray on {r['cpus']:g} CPUs; actor call round trip {r['rtt_ms']:.2f} ms",
        "",
        "| intake | chunk | pushers | shards | transitions/s | vs naive x1 |",
        "|--------|------:|--------:|-------:|--------------:|------------:|",
    ]
    for row in r["intake"]:
        lines.append(
            f"| {row['what']} | {row['chunk']} | {row['pushers']} | {row['shards']} | "
            f"{row['rate']:,.0f} | {row['rate'] / naive:.2f}x |"
        )
    s = r["sampling"]
    lines += [
        "",
        "| learner fed by | updates/s | vs in-process |",
        "|----------------|----------:|--------------:|",
        f"| in-process buffer | {s['in_process']:.1f} | 1.00x |",
        f"| Ray, prefetch | {s['ray']:.1f} | {s['ray'] / s['in_process']:.2f}x |",
        f"| Ray, prefetch, 2 pushers | {s['ray_pushing']:.1f} | "
        f"{s['ray_pushing'] / s['in_process']:.2f}x |",
        "",
        "| trainer | env steps/s | vs single | policy lag p50/p95 | samples/insert held (target) |",
        "|---------|------------:|----------:|-------------------:|-----------------------------:|",
    ]
    single = r["pipeline"][0]["env_steps_per_s"]
    for row in r["pipeline"]:
        lag = (
            f"{row['policy_lag_p50']:g} / {row['policy_lag_p95']:g}"
            if "policy_lag_p50" in row
            else "-"
        )
        spi = f"{row['spi_held']:.3f} ({row['spi_target']:.3f})" if "spi_held" in row else "-"
        lines.append(
            f"| {row['mode']} | {row['env_steps_per_s']:.0f} | "
            f"{row['env_steps_per_s'] / single:.2f}x | {lag} | {spi} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--episodes", type=int, default=300, help="episodes per pipeline row")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    report = run(
        args.seconds,
        episodes=args.episodes,
        progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True),
    )
    print(format_report(report))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
