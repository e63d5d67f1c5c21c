"""Smoke test of benchmarks/bench_learner: report structure, and that the loop peer is fair.

Tiny budgets (batch 32, hidden 16x16, a few updates); speed is never asserted.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import pytest
import torch

from agents.networks import StackedMLP, to_modules
from benchmarks import bench_learner as bl
from benchmarks import run as bench_run

pytestmark = pytest.mark.in_process

BATCH, HIDDEN = 32, (16, 16)
ROW_KEYS = {"algorithm", "critic", "critic_in", "kind", "updates", "seconds", "updates_per_s"}
ROW_KEYS |= {"chunks", "ms_per_update", "ms_per_update_median_chunk", "gflop_per_update", "gflops"}


def per_agent(module: torch.nn.Module) -> list[torch.nn.Sequential]:
    assert isinstance(module, StackedMLP)
    return to_modules(module)


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread (tiny tensors; a shared machine stalls threads), restored after.

    ``run(torch_threads=...)`` sets torch's threads process-wide, hence the restore.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield 1
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def spec():
    return bl.spec_5v5()


@pytest.fixture(scope="module")
def pool(spec):
    return bl.sample_pool(spec, BATCH, pool=2)


def test_report_structure(one_thread) -> None:
    report = bl.run(
        0.01, 0.0, torch_threads=one_thread, chunks=1, peak_size=64, batch=BATCH, hidden=HIDDEN
    )
    kinds = ["fused", "fused_split", "loop", "fused_bf16", "loop_bf16"]
    cases = [(a, m) for a in bl.ALGORITHMS for m in bl.MODES]
    assert [(r["algorithm"], r["critic"], r["kind"]) for r in report["rows"]] == [
        (a, m, k) for a, m in cases for k in kinds
    ]
    for row in report["rows"]:
        assert set(row) == ROW_KEYS
        assert row["updates"] >= 1 and row["seconds"] > 0 and row["updates_per_s"] > 0
        assert row["critic_in"] == {"team": 430, "all": 860}[row["critic"]]
    names = [(q["algorithm"], q["critic"], q["name"]) for q in report["ratios"]]
    ratio_names = (
        "fused/loop",
        "fused_split/loop",
        "fused_bf16/loop",
        "fused_bf16/loop_bf16",
        "bf16/fp32",
    )
    assert names == [(a, m, n) for a, m in cases for n in ratio_names]
    targets = {q["name"]: q["target"] for q in report["ratios"]}
    assert targets["fused/loop"] == targets["fused_bf16/loop"] == bl.TARGET
    assert targets["bf16/fp32"] is None
    assert report["peak"]["gflops"] > 0 and report["team_batch_ms"] > 0
    assert report["config"]["spec"]["obs_dim"] == 83
    json.dumps(report)  # JSON-ready as it is
    text = bl.format_report(report)
    assert "fused_bf16/loop " in text and "precision='bfloat16'" in text
    flops = {r["kind"]: r["gflop_per_update"] for r in report["rows"][:5]}
    assert flops["fused"] == flops["loop"] > flops["fused_split"] == flops["fused_bf16"]


def test_listed_in_run_all() -> None:
    assert bench_run.BENCHMARKS["learner"] == "benchmarks.bench_learner"
    assert bench_run.BENCHMARKS["networks"] == "benchmarks.bench_networks"


def test_flop_count_of_one_layer() -> None:
    dims = [(4, 2)]
    assert bl.mlp_flops(10, dims, params=False, inp=False) == 160  # forward only
    assert bl.mlp_flops(10, dims, params=True, inp=False) == 320  # + weight grads
    assert bl.mlp_flops(10, dims, params=False, inp=True) == 320  # + input grads
    assert bl.mlp_flops(10, dims, params=True, inp=True) == 480


@pytest.mark.parametrize(("algorithm", "twins"), [("maddpg", 1), ("masac", 2)])
def test_the_fused_actor_step_skips_the_context_input_gradient(spec, algorithm, twins) -> None:
    rows, h = spec.n_agents * BATCH, HIDDEN[0]
    context_cols = spec.critic_dim("all") - spec.n_agents * spec.action_dim  # 845
    loop = bl.update_flops(algorithm, spec, "all", BATCH, HIDDEN)
    fused = bl.update_flops(algorithm, spec, "all", BATCH, HIDDEN, split=True)
    assert loop - fused == twins * 2 * rows * context_cols * h


def test_loop_starts_from_our_weights(spec) -> None:
    ours, loop = bl.make_pair("maddpg", "all", spec, BATCH, HIDDEN)
    for mine, theirs in zip(per_agent(ours.critic), loop.critics, strict=True):
        for a, b in zip(mine.parameters(), theirs.parameters(), strict=True):
            assert torch.equal(a, b)
    assert loop.critics[0][0].in_features == 860


@pytest.mark.parametrize("mode", ["team", "all"])
def test_maddpg_loop_computes_our_losses(spec, pool, mode) -> None:
    """Same batch, same initial weights: the same losses and the same weights after."""
    ours, loop = bl.make_pair("maddpg", mode, spec, BATCH, HIDDEN)
    loop.actors = per_agent(ours.actor)  # copied again here, not trusted from make_pair
    loop.critics = per_agent(ours.critic)
    loop.actor_opts = [bl._adam([m], ours.config.actor_lr) for m in loop.actors]
    loop.critic_opts = [bl._adam([m], ours.config.critic_lr) for m in loop.critics]
    mine, theirs = ours.update(pool[0]), loop.update(pool[0])
    for key in ("critic_loss", "actor_loss"):
        assert theirs[key] == pytest.approx(mine[key], rel=1e-5, abs=1e-7)
    after = [per_agent(ours.actor), per_agent(ours.critic), per_agent(ours.critic_target)]
    loop_after: list[Sequence[torch.nn.Module]] = [loop.actors, loop.critics, loop.critic_targets]
    for ours_nets, loop_nets in zip(after, loop_after, strict=True):
        for a, b in zip(ours_nets, loop_nets, strict=True):
            for p, q in zip(a.parameters(), b.parameters(), strict=True):
                torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


def test_masac_loop_computes_our_losses(spec, pool) -> None:
    ours, loop = bl.make_pair("masac", "team", spec, BATCH, HIDDEN)
    for sample in pool:
        mine, theirs = ours.update(sample), loop.update(sample)
        for key in ("critic_loss", "actor_loss", "alpha"):
            assert theirs[key] == pytest.approx(mine[key], rel=1e-5, abs=1e-7)
    np.testing.assert_allclose(
        torch.stack(loop.log_alphas).detach().numpy(),
        ours.log_alpha.detach().view(-1).numpy(),
        rtol=1e-5,
    )
