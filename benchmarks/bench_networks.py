"""Team critic update speed: a Python loop over per-agent MLPs against one StackedMLP.

One *update* is forward + backward + Adam step of the critics of a whole team of 10 agents on
a batch of 512, hidden 2x128, output 1 (a Q value), float32, torch's default thread count.
Critic inputs are a MADDPG critic's: its own team (5 x (83 obs + 3 actions) = 430) or all
10 agents (860). The input rows are the same for every agent's critic (a centralized input).

Rows, one after the other in one process, each timed for a fixed budget after a warm-up:

* ``loop``: 10 ``nn.Sequential`` critics, each with its own Adam; per agent: forward, MSE,
  backward, step (the per-agent code path of a typical MADDPG).
* ``stacked``: one :class:`agents.networks.StackedMLP` fed the ``(B, in)`` input (broadcast to
  the agents as a view), one loss over the team, one Adam.
* ``stacked_nbi``: the same fed an explicit ``(n, B, in)`` input (one input per agent).
* ``shared``: :class:`agents.networks.SharedMLP` (one network, one-hot agent id), for scale.

GFLOP/s counts the forward matmuls, 2 * B * n * sum(in * out), times 3 for forward + backward,
against the float32 matmul peak measured here on a large square matmul.

    python -m benchmarks.bench_networks [--seconds S] [--warmup W] [--device D] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from agents.networks import SharedMLP, StackedMLP, layer_dims, sequential

N_AGENTS, BATCH, HIDDEN, OUT = 10, 512, (128, 128), 1
IN_DIMS = {"team": 5 * (83 + 3), "all": 10 * (83 + 3)}  # 430, 860
KINDS = ("loop", "stacked", "stacked_nbi", "shared")
Step = Callable[[], None]


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_calls(fn: Step, seconds: float, device: torch.device) -> tuple[int, float]:
    """Call ``fn`` until ``seconds`` have passed; (calls, elapsed seconds)."""
    calls, start = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        sync(device)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls, elapsed


def matmul_peak(
    device: torch.device, size: int, reps: int = 5, dtype: torch.dtype = torch.float32
) -> float:
    """Best GFLOP/s of ``reps`` timed ``size x size`` matmuls in ``dtype`` (after two untimed)."""
    a = torch.randn(size, size, device=device, dtype=dtype)
    b = torch.randn(size, size, device=device, dtype=dtype)
    for _ in range(2):  # untimed: thread pool start, page faults, kernel selection
        torch.mm(a, b)
    best = float("inf")
    for _ in range(reps):
        sync(device)
        t = time.perf_counter()
        torch.mm(a, b)
        sync(device)
        best = min(best, time.perf_counter() - t)
    return 2 * size**3 / best / 1e9


def forward_flops(n: int, batch: int, in_dim: int) -> int:
    """Multiply-adds x 2 of the forward matmuls of n critics."""
    return 2 * batch * n * sum(i * o for i, o in layer_dims(in_dim, OUT, HIDDEN))


def loop_step(x: torch.Tensor, target: torch.Tensor) -> Step:
    """Per agent: forward, MSE, backward, Adam step, in a Python loop."""
    nets = [sequential(x.shape[-1], OUT, HIDDEN, device=x.device) for _ in range(N_AGENTS)]
    opts = [torch.optim.Adam(net.parameters(), lr=1e-3) for net in nets]

    def step() -> None:
        for net, opt, tgt in zip(nets, opts, target, strict=True):
            loss = nn.functional.mse_loss(net(x), tgt)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    return step


def team_step(net: nn.Module, x: torch.Tensor, target: torch.Tensor) -> Step:
    """One forward of the team's critics, one loss (sum of per-agent MSEs), one Adam step."""
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)

    def step() -> None:
        loss = nn.functional.mse_loss(net(x), target, reduction="none").mean(dim=(1, 2)).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def make_step(kind: str, in_dim: int, device: torch.device) -> Step:
    x = torch.randn(BATCH, in_dim, device=device)
    target = torch.randn(N_AGENTS, BATCH, OUT, device=device)
    if kind == "loop":
        return loop_step(x, target)
    if kind == "stacked":
        return team_step(StackedMLP(N_AGENTS, in_dim, OUT, HIDDEN, device=device), x, target)
    if kind == "stacked_nbi":
        net = StackedMLP(N_AGENTS, in_dim, OUT, HIDDEN, device=device)
        return team_step(net, x.expand(N_AGENTS, -1, -1).contiguous(), target)
    if kind == "shared":
        return team_step(SharedMLP(N_AGENTS, in_dim, OUT, HIDDEN, device=device), x, target)
    raise ValueError(f"unknown kind {kind!r}; expected one of {KINDS}")


def executed_flops(kind: str, n: int, batch: int, in_dim: int) -> int:
    """Matmul flops one update runs: forward, weight grads, input grads but the first layer's.

    The input needs no gradient, so the first layer's backward is its weight grad alone; the
    shared net's first layer runs once on a broadcast input, not once per agent.
    """
    forward = forward_flops(n, batch, in_dim)
    first = 2 * batch * n * in_dim * HIDDEN[0]
    if kind == "shared":
        return 3 * (forward - first) + 2 * first // n
    return 3 * forward - first


def measure(
    kind: str, critic: str, seconds: float, warmup: float, device: torch.device, chunks: int = 4
) -> dict[str, Any]:
    """One row: the best rate over ``chunks`` timed chunks of ``seconds / chunks`` each.

    The best chunk rather than the mean keeps bursts of other load on a shared machine out.
    """
    in_dim = IN_DIMS[critic]
    step = make_step(kind, in_dim, device)
    for _ in range(3):  # first calls: allocations, kernel selection
        step()
    time_calls(step, warmup, device)
    timed = [time_calls(step, seconds / chunks, device) for _ in range(chunks)]
    rate = max(calls / elapsed for calls, elapsed in timed)
    return {
        "kind": kind,
        "critic": critic,
        "in_dim": in_dim,
        "updates": sum(c for c, _ in timed),
        "seconds": sum(e for _, e in timed),
        "updates_per_s": rate,
        "ms_per_update": 1e3 / rate,
        "gflops_3x_forward": rate * 3 * forward_flops(N_AGENTS, BATCH, in_dim) / 1e9,
        "gflops_executed": rate * executed_flops(kind, N_AGENTS, BATCH, in_dim) / 1e9,
    }


def machine(device: torch.device) -> dict[str, Any]:
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor()
    return {
        "device": str(device),
        "device_name": name or platform.machine(),
        "nproc": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
    }


def run(
    seconds: float = 2.0,
    warmup: float = 0.5,
    device: str | None = None,
    kinds: Sequence[str] = KINDS,
    peak_size: int | None = None,
    progress: Callable[[str], None] | None = None,
    torch_threads: int | None = None,
) -> dict[str, Any]:
    """Measure every (critic, kind) row; the report as a JSON-ready dict.

    The keywords ``progress`` and ``torch_threads`` (None: torch's default) match
    ``benchmarks.run``'s call of each benchmark's ``run``.
    """
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    size = peak_size or (8192 if dev.type == "cuda" else 2048)
    peak = matmul_peak(dev, size)
    rows = []
    for critic in IN_DIMS:
        for kind in kinds:
            if progress:
                progress(f"{critic} {kind}")
            rows.append(measure(kind, critic, seconds, warmup, dev))
    return {
        "machine": machine(dev),
        "config": {"agents": N_AGENTS, "batch": BATCH, "hidden": list(HIDDEN), "out": OUT},
        "peak": {"size": size, "gflops": peak},
        "rows": rows,
        "ratios": ratios(rows),
    }


def ratios(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """updates/s of each fused kind over the loop's, per critic input."""
    by = {(r["critic"], r["kind"]): r["updates_per_s"] for r in rows}
    return [
        {"critic": c, "kind": k, "vs_loop": by[c, k] / by[c, "loop"]}
        for (c, k) in by
        if k != "loop" and (c, "loop") in by
    ]


def format_report(report: dict[str, Any]) -> str:
    m, cfg, peak = report["machine"], report["config"], report["peak"]
    ratio = {(q["critic"], q["kind"]): q["vs_loop"] for q in report["ratios"]}
    head = (
        f"| {'critic input':<12} | {'kind':<11} | {'updates/s':>9} | {'ms/update':>9} "
        f"| {'GFLOP/s 3xF':>11} | {'GFLOP/s run':>11} | {'% peak':>6} | {'vs loop':>7} |"
    )
    lines = [
        f"Critic updates (fwd+bwd+Adam), {cfg['agents']} agents, batch {cfg['batch']}, hidden "
        f"{cfg['hidden']}, float32 on {m['device']} ({m['device_name']}, "
        f"{m['torch_threads']} torch threads)",
        f"float32 matmul peak ({peak['size']}^3): {peak['gflops']:.1f} GFLOP/s",
        "",
        head,
        "|" + "|".join("-" * len(c) for c in head.split("|")[1:-1]) + "|",
    ]
    for r in report["rows"]:
        q = ratio.get((r["critic"], r["kind"]))
        lines.append(
            f"| {r['critic'] + ' (' + str(r['in_dim']) + ')':<12} | {r['kind']:<11} "
            f"| {r['updates_per_s']:>9.1f} | {r['ms_per_update']:>9.2f} "
            f"| {r['gflops_3x_forward']:>11.1f} | {r['gflops_executed']:>11.1f} "
            f"| {100 * r['gflops_executed'] / peak['gflops']:>5.1f}% "
            f"| {'-' if q is None else f'{q:.2f}x':>7} |"
        )
    lines += [
        "",
        "GFLOP/s 3xF: 3 x forward matmul flops per update (shared: as if n first layers);",
        "GFLOP/s run: matmul flops actually run (no input grad at layer 1; shared layer 1 once);",
        "% peak: run over the measured matmul peak.",
    ]
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="timed budget per row (s)")
    ap.add_argument("--warmup", type=float, default=0.5, help="warm-up per row (s)")
    ap.add_argument("--device", default=None, help="cpu / cuda (default: cuda if available)")
    ap.add_argument("--json", type=Path, default=None, help="also write the report here")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    report = run(args.seconds, args.warmup, args.device)
    print(format_report(report))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
