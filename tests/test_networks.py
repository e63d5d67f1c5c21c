"""Stacked per-agent networks (agents/networks.py) against plain per-agent torch modules."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from agents.networks import (
    SharedMLP,
    StackedLinear,
    StackedMLP,
    forward_split,
    from_modules,
    make_mlp,
    polyak_update,
    sequential,
    to_modules,
)

pytestmark = pytest.mark.in_process

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
N, B, IN, OUT, HIDDEN = 4, 7, 11, 3, (16, 9)
F64 = {"rtol": 1e-12, "atol": 1e-12}


def per_agent(seed: int = 0, activation: str = "relu", device: str = "cpu") -> list[nn.Sequential]:
    torch.manual_seed(seed)
    return [sequential(IN, OUT, HIDDEN, activation, device, torch.float64) for _ in range(N)]


def loop_forward(modules: list[nn.Sequential], x: torch.Tensor) -> torch.Tensor:
    if x.dim() == 2:
        return torch.stack([m(x) for m in modules])
    return torch.stack([m(xi) for m, xi in zip(modules, x, strict=True)])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("activation", ["relu", "tanh"])
@pytest.mark.parametrize("broadcast", [False, True])
def test_stacked_equals_per_agent(device: str, activation: str, broadcast: bool) -> None:
    modules = per_agent(activation=activation, device=device)
    stacked = from_modules(modules)
    assert isinstance(stacked, StackedMLP) and stacked.activation == activation
    assert stacked.layers[0].weight.device.type == device
    shape = (B, IN) if broadcast else (N, B, IN)
    x_loop = torch.randn(*shape, dtype=torch.float64, device=device, requires_grad=True)
    x_stk = x_loop.detach().clone().requires_grad_(True)
    y_loop, y_stk = loop_forward(modules, x_loop), stacked(x_stk)
    assert y_stk.shape == (N, B, OUT)
    torch.testing.assert_close(y_stk, y_loop, **F64)
    g = torch.randn_like(y_loop)
    (y_loop * g).sum().backward()
    (y_stk * g).sum().backward()
    torch.testing.assert_close(x_stk.grad, x_loop.grad, **F64)
    for k, layer in enumerate(stacked.layers):
        lins = [m[2 * k] for m in modules]
        w_grad = torch.stack([lin.weight.grad.t() for lin in lins])
        b_grad = torch.stack([lin.bias.grad.unsqueeze(0) for lin in lins])
        torch.testing.assert_close(layer.weight.grad, w_grad, **F64)
        torch.testing.assert_close(layer.bias.grad, b_grad, **F64)


def test_to_modules_round_trip() -> None:
    stacked = StackedMLP(N, IN, OUT, HIDDEN, "tanh", dtype=torch.float64)
    modules = to_modules(stacked)
    assert len(modules) == N
    assert [type(m) for m in modules[0]] == [nn.Linear, nn.Tanh, nn.Linear, nn.Tanh, nn.Linear]
    assert all(p.dtype == torch.float64 for p in modules[0].parameters())
    x = torch.randn(N, B, IN, dtype=torch.float64)
    torch.testing.assert_close(loop_forward(modules, x), stacked(x), **F64)
    back = from_modules(modules)
    for a, b in zip(back.state_dict().values(), stacked.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    with torch.no_grad():  # copies, not views
        modules[0][0].weight.zero_()
    assert stacked.layers[0].weight.abs().sum() > 0


def test_from_modules_rejects_mismatch() -> None:
    modules = per_agent()
    with pytest.raises(ValueError):
        from_modules([*modules, sequential(IN, OUT, (16,))])
    with pytest.raises(ValueError):
        from_modules([])
    with pytest.raises(ValueError):
        from_modules([nn.Sequential(nn.Linear(3, 4), nn.Sigmoid(), nn.Linear(4, 1))])


@pytest.mark.parametrize("fan_in", [5, 300])
def test_init_matches_nn_linear(fan_in: int) -> None:
    n, fan_out = 64, 64
    torch.manual_seed(0)
    layer = StackedLinear(n, fan_in, fan_out)
    ref = nn.Linear(fan_in, fan_out * n)  # same bound law, as many weights
    bound = 1 / math.sqrt(fan_in)
    assert layer.weight.shape == (n, fan_in, fan_out) and layer.bias.shape == (n, 1, fan_out)
    for ours, theirs in ((layer.weight, ref.weight), (layer.bias, ref.bias)):
        assert ours.abs().max() <= bound and theirs.abs().max() <= bound
        assert ours.abs().max() > 0.95 * bound  # fills the interval
        # U(-b, b): mean 0, std b / sqrt(3); ours and nn.Linear's agree within sampling noise
        se = bound / math.sqrt(3 * ours.numel())
        assert abs(ours.mean().item()) < 5 * se
        assert ours.std().item() == pytest.approx(bound / math.sqrt(3), rel=0.05)
        assert ours.std().item() == pytest.approx(theirs.std().item(), rel=0.05)
    probs = torch.linspace(0.05, 0.95, 19)  # quantiles of U(-b, b) are linear in the level
    got = torch.quantile(layer.weight.flatten(), probs)
    torch.testing.assert_close(got, bound * (2 * probs - 1), rtol=0, atol=0.02 * bound)
    agent_stds = layer.weight.flatten(1).std(dim=1)  # every agent drawn, none left at zero
    assert torch.all((agent_stds - bound / math.sqrt(3)).abs() < 0.25 * bound / math.sqrt(3))


def test_broadcast_input_equals_repeat() -> None:
    torch.manual_seed(1)
    stacked = StackedMLP(N, IN, OUT, HIDDEN, dtype=torch.float64)
    x = torch.randn(B, IN, dtype=torch.float64)
    torch.testing.assert_close(stacked(x), stacked(x.expand(N, B, IN).clone()), **F64)
    layer = stacked.layers[0]
    torch.testing.assert_close(layer(x), layer(x.repeat(N, 1, 1)), **F64)


def test_bad_input_shapes() -> None:
    stacked, shared = StackedMLP(N, IN, OUT, HIDDEN), SharedMLP(N, IN, OUT, HIDDEN)
    for net in (stacked, shared):
        for shape in ((N + 1, B, IN), (N, B, IN + 1), (B, IN + 1), (IN,)):
            with pytest.raises(ValueError):
                net(torch.randn(*shape))


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("broadcast", [False, True])
def test_shared_mlp(device: str, broadcast: bool) -> None:
    torch.manual_seed(2)
    shared = SharedMLP(N, IN, OUT, HIDDEN, device=device, dtype=torch.float64)
    assert sum(isinstance(m, nn.Linear) for m in shared.modules()) == len(HIDDEN) + 1
    assert shared.net[0].in_features == IN + N
    shape = (B, IN) if broadcast else (N, B, IN)
    x = torch.randn(*shape, dtype=torch.float64, device=device)
    y = shared(x)
    assert y.shape == (N, B, OUT) and y.device.type == device
    explicit = shared.net(shared.one_hot_inputs(x)).view(N, B, OUT)  # [x_i, onehot(i)] rows
    torch.testing.assert_close(y, explicit, **F64)
    same = shared(x[0] if not broadcast else x)  # one input row set for every agent
    for i in range(1, N):  # the agent id alone changes the output
        assert (same[i] - same[0]).abs().max() > 1e-6
    y.square().sum().backward()
    for p in shared.net.parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0
    assert shared.net[0].weight.grad[:, IN:].abs().sum(dim=0).min() > 0  # every id column


def test_make_mlp() -> None:
    assert isinstance(make_mlp(N, IN, OUT, HIDDEN, shared=False), StackedMLP)
    shared = make_mlp(N, IN, OUT, HIDDEN, shared=True)
    assert isinstance(shared, SharedMLP)
    assert shared(torch.randn(N, B, IN)).shape == (N, B, OUT)
    stacked = make_mlp(N, IN, OUT, HIDDEN, shared=False)
    assert sum(p.numel() for p in stacked.parameters()) == N * sum(
        p.numel() for p in sequential(IN, OUT, HIDDEN).parameters()
    )


def pair(values_t: list[float], values_o: list[float]) -> tuple[nn.Module, nn.Module]:
    t, o = nn.Linear(1, 2), nn.Linear(1, 2)
    with torch.no_grad():
        for m, v in ((t, values_t), (o, values_o)):
            m.weight.copy_(torch.tensor(v[:2]).view(2, 1))
            m.bias.copy_(torch.tensor(v[2:]))
    return t, o


def flat(m: nn.Module) -> list[float]:
    return torch.cat([p.detach().flatten() for p in m.parameters()]).tolist()


def test_polyak_arithmetic() -> None:
    t, o = pair([1.0, -2.0, 0.5, 4.0], [3.0, 2.0, -0.5, 0.0])
    polyak_update(t, o, 0.01)  # 0.99 * t + 0.01 * o, by hand
    assert flat(t) == pytest.approx([1.02, -1.96, 0.49, 3.96], abs=1e-6)
    assert flat(o) == [3.0, 2.0, -0.5, 0.0]  # online untouched
    before = flat(t)
    polyak_update(t, o, 0.0)
    assert flat(t) == before
    polyak_update(t, o, 1.0)
    assert flat(t) == flat(o)


def test_polyak_stacked_and_bad_tau() -> None:
    torch.manual_seed(3)
    online, target = StackedMLP(N, IN, OUT, HIDDEN), StackedMLP(N, IN, OUT, HIDDEN)
    expect = [
        0.75 * t + 0.25 * o for t, o in zip(target.parameters(), online.parameters(), strict=True)
    ]
    polyak_update(target, online, 0.25)
    for got, want in zip(target.parameters(), expect, strict=True):
        torch.testing.assert_close(got, want)
    for tau in (-0.01, 1.01, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            polyak_update(target, online, tau)
    with pytest.raises(ValueError):
        polyak_update(target, StackedMLP(N, IN, OUT, (16,)), 0.5)


def test_benchmark_smoke() -> None:
    """Report structure on tiny budgets (speed is never asserted)."""
    from benchmarks import bench_networks

    report = bench_networks.run(0.02, 0.0, "cpu", kinds=("loop", "stacked"), peak_size=64)
    rows = report["rows"]
    assert [(r["critic"], r["kind"]) for r in rows] == [
        (c, k) for c in bench_networks.IN_DIMS for k in ("loop", "stacked")
    ]
    assert all(r["updates"] >= 1 and r["updates_per_s"] > 0 for r in rows)
    assert [q["kind"] for q in report["ratios"]] == ["stacked", "stacked"]
    assert report["peak"]["gflops"] > 0
    assert "vs loop" in bench_networks.format_report(report)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("shared", [False, True])
def test_forward_split_equals_the_concatenated_call_and_its_tail_gradient(
    device: str, shared: bool
) -> None:
    """A critic on [shared context, each agent's actions]: same outputs and action gradients
    as the concatenated input, in float64 (only the rounding differs)."""
    torch.manual_seed(3)
    net = make_mlp(N, IN, OUT, HIDDEN, shared=shared, device=device, dtype=torch.float64)
    net.requires_grad_(False)  # as during the actor update: only the actions learn
    dc = IN - 5
    context = torch.randn(B, dc, dtype=torch.float64, device=device)
    tail = torch.randn(N, B, 5, dtype=torch.float64, device=device, requires_grad=True)
    whole = net(torch.cat([context.expand(N, -1, -1), tail], dim=-1))
    (g_whole,) = torch.autograd.grad(whole.square().sum(), tail)
    split = forward_split(net, context, tail)
    (g_split,) = torch.autograd.grad(split.square().sum(), tail)
    torch.testing.assert_close(split, whole, **F64)
    torch.testing.assert_close(g_split, g_whole, **F64)
    with pytest.raises(ValueError, match=r"Dc \+ Dt = 11"):
        forward_split(net, context, tail[..., :4])
