"""Networks for the N agents of a team as one module: stacked weights, no Python loop over agents.

Layout: agent-major tensors ``(N, B, features)`` (N agents, B batch rows). Every module here
also takes a ``(B, features)`` input, the same rows for every agent (a centralized critic's
input), and broadcasts it to the N agents without copying it N times.

* :class:`StackedLinear`: N independent ``nn.Linear`` layers, weight ``(N, in, out)`` and bias
  ``(N, 1, out)``, one ``torch.baddbmm`` per call; initialised as ``nn.Linear`` is.
* :class:`StackedMLP`: StackedLinear layers with an activation between them (none at the end).
* :class:`SharedMLP`: parameter sharing, ONE network for all agents, whose input is the agent's
  features followed by a one-hot agent id; same call and output shape as StackedMLP.
* :func:`make_mlp`: StackedMLP or SharedMLP by a flag.
* :func:`forward_split`: the network on ``[shared context, per-agent tail]`` without forming
  the context's input gradient (a critic during the actor update).
* :func:`from_modules` / :func:`to_modules`: copy weights between N per-agent
  ``nn.Sequential(nn.Linear, act, ..., nn.Linear)`` and a StackedMLP (``nn.Linear`` stores its
  weight as ``(out, in)``, StackedLinear as ``(in, out)`` per agent).
* :func:`polyak_update`: soft target update ``target <- (1 - tau) * target + tau * online``.

Parameters follow the module's device and dtype (``device=`` / ``dtype=`` at construction or
``.to()``); nothing here names a device.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import cast

import torch
from torch import Tensor, nn

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
}


def activation_module(name: str) -> nn.Module:
    """A fresh activation module by name (a key of :data:`ACTIVATIONS`)."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; expected one of {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]()


def activation_name(module: nn.Module) -> str:
    """The name under which :data:`ACTIVATIONS` holds ``module``'s class."""
    for name, cls in ACTIVATIONS.items():
        if type(module) is cls:
            return name
    raise ValueError(f"unsupported activation module {module!r}")


def linear_bound(fan_in: int) -> float:
    """``nn.Linear``'s init bound: kaiming-uniform with a=sqrt(5) is U(-1/sqrt(in), 1/sqrt(in))."""
    return 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0


class StackedLinear(nn.Module):
    """N independent linear layers: ``y[i] = x[i] @ weight[i] + bias[i]`` for agent i.

    ``forward`` takes ``(n, B, fan_in)`` (one input per agent) or ``(B, fan_in)`` (the same input
    for all agents, broadcast as a stride-0 view) and returns ``(n, B, fan_out)``.
    """

    def __init__(
        self,
        n: int,
        fan_in: int,
        fan_out: int,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        if min(n, fan_in, fan_out) < 1:
            raise ValueError(f"n, fan_in, fan_out must be >= 1, got {n}, {fan_in}, {fan_out}")
        self.n, self.fan_in, self.fan_out = n, fan_in, fan_out
        self.weight = nn.Parameter(torch.empty(n, fan_in, fan_out, device=device, dtype=dtype))
        self.bias = nn.Parameter(torch.empty(n, 1, fan_out, device=device, dtype=dtype))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Per agent as ``nn.Linear.reset_parameters``: weight and bias U(-b, b), b=1/sqrt(in)."""
        bound = linear_bound(self.fan_in)
        with torch.no_grad():
            self.weight.uniform_(-bound, bound)
            self.bias.uniform_(-bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 2:  # same rows for every agent: a stride-0 view, no n copies
            x = x.unsqueeze(0).expand(self.n, -1, -1)
        if x.dim() != 3 or x.shape[0] != self.n or x.shape[2] != self.fan_in:
            raise ValueError(
                f"expected input (n={self.n}, B, {self.fan_in}) or (B, {self.fan_in}), "
                f"got {tuple(x.shape)}"
            )
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"n={self.n}, fan_in={self.fan_in}, fan_out={self.fan_out}"


def layer_dims(in_dim: int, out_dim: int, hidden: Sequence[int]) -> list[tuple[int, int]]:
    """``(fan_in, fan_out)`` of each linear layer of an MLP."""
    dims = [in_dim, *hidden, out_dim]
    return list(zip(dims[:-1], dims[1:], strict=True))


class StackedMLP(nn.Module):
    """N independent MLPs (one per agent) as stacked layers: ``(n, B, in) -> (n, B, out)``.

    A ``(B, in)`` input is fed to every agent's MLP. The activation sits between layers, none
    after the last one.
    """

    def __init__(
        self,
        n: int,
        in_dim: int,
        out_dim: int,
        hidden: Sequence[int] = (128, 128),
        activation: str = "relu",
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.n, self.in_dim, self.out_dim = n, in_dim, out_dim
        self.hidden = tuple(hidden)
        self.activation = activation
        self.act = activation_module(activation)
        self.layers = nn.ModuleList(
            StackedLinear(n, i, o, device=device, dtype=dtype)
            for i, o in layer_dims(in_dim, out_dim, self.hidden)
        )

    @property
    def linears(self) -> list[StackedLinear]:
        """The StackedLinear layers, input first."""
        return [cast(StackedLinear, m) for m in self.layers]

    def forward(self, x: Tensor) -> Tensor:
        *inner, last = self.linears
        for layer in inner:
            x = self.act(layer(x))
        return last(x)


class SharedMLP(nn.Module):
    """ONE MLP shared by the n agents; agent i's input is ``[x_i, onehot(i)]``.

    Same call as :class:`StackedMLP`: ``(n, B, in_dim)`` or ``(B, in_dim)`` in, ``(n, B, out)``
    out. ``self.net`` is a plain ``nn.Sequential`` whose first layer takes ``in_dim + n``
    features. The one-hot part of the first layer is evaluated as a per-agent bias (its weight
    column for agent i), equal to concatenating the one-hot but without building it; a
    broadcast ``(B, in_dim)`` input thus goes through the first matmul once, not n times.
    """

    def __init__(
        self,
        n: int,
        in_dim: int,
        out_dim: int,
        hidden: Sequence[int] = (128, 128),
        activation: str = "relu",
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__()
        self.n, self.in_dim, self.out_dim = n, in_dim, out_dim
        self.hidden = tuple(hidden)
        self.activation = activation
        self.net = sequential(in_dim + n, out_dim, self.hidden, activation, device, dtype)

    def first_layer(self, x: Tensor) -> Tensor:
        """First linear layer on ``[x, onehot(agent)]``: ``(n, B, h)`` (pre-activation)."""
        lin = cast(nn.Linear, self.net[0])
        w_x, w_id = lin.weight[:, : self.in_dim], lin.weight[:, self.in_dim :]
        agent_bias = w_id.t().unsqueeze(1)  # (n, 1, h): W @ onehot(i) is column i
        if lin.bias is not None:
            agent_bias = agent_bias + lin.bias
        return torch.nn.functional.linear(x, w_x) + agent_bias

    def forward(self, x: Tensor) -> Tensor:
        if (
            x.shape[-1] != self.in_dim
            or x.dim() not in (2, 3)
            or (x.dim() == 3 and x.shape[0] != self.n)
        ):
            raise ValueError(
                f"expected input (n={self.n}, B, {self.in_dim}) or (B, {self.in_dim}), "
                f"got {tuple(x.shape)}"
            )
        return self.net[1:](self.first_layer(x))

    def forward_ids(self, x: Tensor, ids: Tensor) -> Tensor:
        """Flat samples of mixed agents: ``x`` (M, in_dim), ``ids`` (M,) each row's agent;
        returns (M, out).  The same function as ``forward`` row by row, without the agent
        axis, so a batch can hold only the samples that matter (e.g. UAVs that acted)."""
        if x.dim() != 2 or x.shape[-1] != self.in_dim or ids.shape != x.shape[:1]:
            raise ValueError(
                f"expected x (M, {self.in_dim}) and ids (M,), got {tuple(x.shape)} and "
                f"{tuple(ids.shape)}"
            )
        lin = cast(nn.Linear, self.net[0])
        w_x, w_id = lin.weight[:, : self.in_dim], lin.weight[:, self.in_dim :]
        h = torch.nn.functional.linear(x, w_x, lin.bias) + w_id.t()[ids]
        return self.net[1:](h)

    def one_hot_inputs(self, x: Tensor) -> Tensor:
        """The explicit network input: ``(n * B, in_dim + n)``, each row ``[x_i, onehot(i)]``."""
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.n, -1, -1)
        ids = torch.eye(self.n, device=x.device, dtype=x.dtype)
        ids = ids.unsqueeze(1).expand(-1, x.shape[1], -1)
        return torch.cat([x, ids], dim=-1).reshape(-1, self.in_dim + self.n)


def sequential(
    in_dim: int,
    out_dim: int,
    hidden: Sequence[int],
    activation: str = "relu",
    device: torch.device | str | None = None,
    dtype: torch.dtype | None = None,
) -> nn.Sequential:
    """A plain ``nn.Sequential(nn.Linear, act, ..., nn.Linear)`` MLP."""
    mods: list[nn.Module] = []
    for i, o in layer_dims(in_dim, out_dim, hidden):
        mods += [nn.Linear(i, o, device=device, dtype=dtype), activation_module(activation)]
    return nn.Sequential(*mods[:-1])


def make_mlp(
    n: int,
    in_dim: int,
    out_dim: int,
    hidden: Sequence[int] = (128, 128),
    shared: bool = False,
    activation: str = "relu",
    device: torch.device | str | None = None,
    dtype: torch.dtype | None = None,
) -> StackedMLP | SharedMLP:
    """n agents' MLPs: one shared network (``shared=True``) or n independent stacked ones."""
    cls = SharedMLP if shared else StackedMLP
    return cls(n, in_dim, out_dim, hidden, activation, device=device, dtype=dtype)


def forward_split(module: StackedMLP | SharedMLP, context: Tensor, tail: Tensor) -> Tensor:
    """``module(cat([context, tail], -1))`` with the first layer as two matmuls.

    ``context`` is ``(B, Dc)``, the same rows for every agent, and ``tail`` ``(n, B, Dt)``,
    each agent's own.  The same function as the concatenated call up to float rounding, but
    cheaper where only ``tail`` needs a gradient (a critic's input during the actor update:
    the context is data, the actions come from the actors): autograd forms the input
    gradient of the ``Dt`` tail columns only, not of all ``Dc + Dt``, and a shared network
    runs the context's matmul once for the n agents instead of n times.
    """
    dc = context.shape[-1]
    if context.dim() != 2 or tail.dim() != 3 or dc + tail.shape[-1] != module.in_dim:
        raise ValueError(
            f"expected context (B, Dc) and tail (n, B, Dt) with Dc + Dt = {module.in_dim}, "
            f"got {tuple(context.shape)} and {tuple(tail.shape)}"
        )
    if isinstance(module, SharedMLP):
        lin = cast(nn.Linear, module.net[0])
        w = lin.weight  # (h, in_dim + n): context, tail, one-hot id columns
        agent_bias = w[:, module.in_dim :].t().unsqueeze(1)  # (n, 1, h)
        if lin.bias is not None:
            agent_bias = agent_bias + lin.bias
        h = nn.functional.linear(context, w[:, :dc]) + (
            nn.functional.linear(tail, w[:, dc : module.in_dim]) + agent_bias
        )
        return module.net[1:](h)
    first, *rest = module.linears
    ctx = context.unsqueeze(0).expand(module.n, -1, -1)
    x = torch.baddbmm(first.bias, ctx, first.weight[:, :dc]) + torch.bmm(tail, first.weight[:, dc:])
    for layer in rest:
        x = layer(module.act(x))
    return x


def split_sequential(module: nn.Sequential) -> tuple[list[nn.Linear], str]:
    """The linear layers of ``Linear, act, Linear, ..., Linear`` and the activation's name."""
    mods = list(module)
    linears = [m for m in mods[0::2] if type(m) is nn.Linear]
    acts = mods[1::2]
    if not linears or len(linears) != len(mods[0::2]) or len(mods) % 2 == 0:
        raise ValueError(f"expected nn.Sequential(nn.Linear, act, ..., nn.Linear), got {module}")
    names = {activation_name(a) for a in acts} or {"relu"}
    if len(names) != 1:
        raise ValueError(f"mixed activations {sorted(names)} in {module}")
    if any(lin.bias is None for lin in linears):
        raise ValueError("nn.Linear layers without bias are not supported")
    return linears, names.pop()


def from_modules(modules: Sequence[nn.Sequential]) -> StackedMLP:
    """A StackedMLP holding copies of the per-agent modules' weights (agent i = modules[i])."""
    if not modules:
        raise ValueError("from_modules needs at least one module")
    split = [split_sequential(m) for m in modules]
    linears0, activation = split[0]
    dims = [(lin.in_features, lin.out_features) for lin in linears0]
    for linears, act in split[1:]:
        if act != activation or [(lin.in_features, lin.out_features) for lin in linears] != dims:
            raise ValueError("all modules must have the same layer sizes and activation")
    w0 = linears0[0].weight
    hidden = [o for _, o in dims[:-1]]
    stacked = StackedMLP(
        len(modules), dims[0][0], dims[-1][1], hidden, activation, w0.device, w0.dtype
    )
    with torch.no_grad():
        for k, layer in enumerate(stacked.linears):
            layer.weight.copy_(torch.stack([lins[k].weight.t() for lins, _ in split]))
            layer.bias.copy_(torch.stack([lins[k].bias.unsqueeze(0) for lins, _ in split]))
    return stacked


def to_modules(stacked: StackedMLP) -> list[nn.Sequential]:
    """Per-agent ``nn.Sequential`` copies of a StackedMLP's networks (same device and dtype)."""
    w0 = stacked.linears[0].weight
    args = (stacked.in_dim, stacked.out_dim, stacked.hidden, stacked.activation)
    modules = [sequential(*args, w0.device, w0.dtype) for _ in range(stacked.n)]
    with torch.no_grad():
        for i, module in enumerate(modules):
            for layer, lin in zip(stacked.linears, split_sequential(module)[0], strict=True):
                lin.weight.copy_(layer.weight[i].t())
                lin.bias.copy_(layer.bias[i, 0])
    return modules


class TanhActor(nn.Module):
    """A deterministic tanh policy: ``tanh(mu(o))``, or for a Gaussian head (means first, then
    log-stds) ``tanh(mean(o))``; agent-major in and out, as the actor it wraps."""

    def __init__(self, actor: nn.Module, action_dim: int, *, gaussian: bool) -> None:
        super().__init__()
        self.actor, self.action_dim, self.gaussian = actor, action_dim, gaussian

    def forward(self, obs: Tensor) -> Tensor:
        out = self.actor(obs)
        if self.gaussian:
            out = out[..., : self.action_dim]  # the mean; the log-std is not needed
        return torch.tanh(out)


@torch.no_grad()
def polyak_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Soft update in place: ``target <- (1 - tau) * target + tau * online`` (parameters only).

    ``tau`` is the fraction moved toward the online network: 0 leaves the target as it is,
    1 copies the online network.
    """
    if not 0.0 <= tau <= 1.0:  # also rejects NaN
        raise ValueError(f"tau must lie in [0, 1], got {tau}")
    t_params: list[Tensor] = list(target.parameters())
    o_params: list[Tensor] = list(online.parameters())
    if len(t_params) != len(o_params):
        raise ValueError(f"target has {len(t_params)} parameters, online {len(o_params)}")
    for t, o in zip(t_params, o_params, strict=True):
        if t.shape != o.shape:
            raise ValueError(f"parameter shapes differ: {tuple(t.shape)} vs {tuple(o.shape)}")
    if tau == 0.0 or not t_params:
        return
    torch._foreach_lerp_(t_params, o_params, float(tau))
