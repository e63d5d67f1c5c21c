"""One full learner update: our fused MADDPG / MASAC against a per-agent Python loop.

Workload: the 5v5 scenario (A = 10 agents, obs 83, state 101, action 3), the red team of 5
learning, float32, batch 512, hidden 2x128, the learners' default config otherwise (grad
clip 0.5, a soft target update after every update). The joint batches come from an
:class:`agents.replay.ReplayBuffer` filled with random transitions; a pool of them is drawn
before timing and cycled, so sampling is never timed. One *update* is ``update(sample)``:
slicing the joint sample into the team's tensors (``agents.batch.team_batch``, the same call on
both sides), the critic step(s), the actor step, the temperature step (MASAC) and the soft
target update.

* ``fused``: :class:`agents.maddpg.MADDPG` / :class:`agents.masac.MASAC`, every agent in one
  batched pass over stacked networks.
* ``loop``: the textbook per-agent implementation written here (:class:`LoopMADDPG`,
  :class:`LoopMASAC`): per agent its own ``nn.Sequential`` actor, critic(s), targets,
  temperature and Adam optimisers, the update a Python loop over agents with the same maths
  (critic inputs of the chosen ``critic_input`` mode, masking by ``active``, per-network grad
  norm clipping). It starts from our learner's weights, so both run the same numbers.
* ``fused_split``: our learner with ``split_critic_input=True`` (the actor update's critic
  pass forms no input gradient for the context columns, ``agents.networks.forward_split``).
* ``fused_bf16``: that and ``precision="bfloat16"`` (forward passes under
  ``torch.autocast(dtype=bfloat16)``; weights, Adam state and losses stay float32): the fast
  recipe, whose learning ``tests/test_learning.py`` checks on CPUs with native bfloat16.
* ``loop_bf16``: the loop under the same autocast, so the fused-against-loop ratio is also
  given at equal precision.

The targets (2x): ``fused/loop`` and ``fused_split/loop`` at float32, and ``fused_bf16/loop``,
the fast recipe against the float32 loop.  ``fused_bf16/loop_bf16`` and ``bf16/fp32`` are
given without a target, to show where the speed comes from.

Rows are timed interleaved (fused chunk, loop chunk, ...) and each keeps its best chunk, which
keeps bursts of other load on a shared machine out of the ratio. On a machine whose cores
other processes also use, torch's default threads (one per core) make every parallel op wait
for a descheduled thread, slowing the loop (more ops) far more than the fused update; the ratio
then measures contention, not fusion, and ``--torch-threads 1`` is the steady measurement.

FLOP counting rule (matmuls only, per update, each implementation's own work): a
linear layer on R rows costs ``2 R in out`` forward; its backward costs the same again for
the weight gradient when its parameters learn and the same again for its input gradient when
something upstream needs it (not at a first layer whose input is data). Rows are
``n_agents x batch`` for every network. MADDPG: target actor and target critic forward;
critic forward + weight and input grads; actor forward + backward; critic forward + input
grads down to the actions (critic frozen; the loop forms the first layer's input gradient for
all D columns, as autograd runs a concatenated input, the fused learner for the team's action
columns only, ``agents.networks.forward_split``). MASAC: the same with two critics and two target
critics, the current actor (no grad) for the next actions instead of a target actor.

    python -m benchmarks.bench_learner [--seconds S] [--warmup W] [--json PATH]
        [--torch-threads N] [--no-bf16] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn

from agents.batch import TeamBatch, TeamSpec, team_batch
from agents.config import CriticInput, MADDPGConfig, MASACConfig
from agents.learner import native_bfloat16
from agents.losses import squashed_gaussian_log_prob
from agents.maddpg import MADDPG
from agents.masac import LOG_STD_MAX, LOG_STD_MIN, MASAC
from agents.networks import StackedMLP, layer_dims, polyak_update, to_modules
from agents.offpolicy import OffPolicyLearner
from agents.replay import ReplayBuffer
from agents.teams import team_spec
from benchmarks.bench_env import write_json
from benchmarks.bench_networks import machine, matmul_peak, sync
from envs.config import ScenarioConfig

BATCH, HIDDEN = 512, (128, 128)
ALGORITHMS = ("maddpg", "masac")
MODES: tuple[CriticInput, ...] = ("team", "all")
POOL = 4  # pre-drawn joint batches cycled through while timing
CHUNKS = 4  # timed chunks per row; the best one counts
TARGET = 2.0  # the goal for fused / loop updates per second
Sample = dict[str, np.ndarray]
Metrics = dict[str, float]


class Learner(Protocol):
    def update(self, sample: Sample) -> Metrics: ...


# ------------------------------------------------------------------ the naive peer
def _masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """One agent's mean of ``x`` (B,) over its active rows."""
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def _with_own(actions: Tensor, i: int, own: Tensor) -> Tensor:
    """(B, n * 3): the team's taken actions (B, n, 3) with agent i's replaced by ``own``."""
    return torch.cat([actions[:, :i], own[:, None], actions[:, i + 1 :]], dim=1).flatten(1)


def _clip(module: nn.Module, max_norm: float) -> None:
    torch.nn.utils.clip_grad_norm_(module.parameters(), max_norm if max_norm > 0 else float("inf"))


def _step(
    opt: torch.optim.Optimizer, loss: Tensor, modules: Sequence[nn.Module], clip: float
) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    for m in modules:
        _clip(m, clip)
    opt.step()


def _per_agent(module: nn.Module) -> list[nn.Sequential]:
    """Per-agent ``nn.Sequential`` copies of one of our stacked (not shared) networks."""
    if not isinstance(module, StackedMLP):
        raise TypeError(f"the loop peer needs stacked networks, got {type(module).__name__}")
    return to_modules(module)


def _target(module: nn.Module) -> nn.Module:
    return copy.deepcopy(module).requires_grad_(False)


def _adam(modules: Sequence[nn.Module], lr: float) -> torch.optim.Adam:
    return torch.optim.Adam([p for m in modules for p in m.parameters()], lr=lr)


class LoopMADDPG:
    """Textbook MADDPG: per agent an actor, a critic, their targets and two Adams; loops."""

    def __init__(self, learner: MADDPG) -> None:
        self.spec, self.config, self.device = learner.spec, learner.config, learner.device
        self.actors = _per_agent(learner.actor)  # same initial weights as ours
        self.critics = _per_agent(learner.critic)
        self.actor_targets = [_target(m) for m in _per_agent(learner.actor_target)]
        self.critic_targets = [_target(m) for m in _per_agent(learner.critic_target)]
        c = self.config
        self.actor_opts = [_adam([m], c.actor_lr) for m in self.actors]
        self.critic_opts = [_adam([m], c.critic_lr) for m in self.critics]
        self.updates = 0

    def update(self, sample: Sample) -> Metrics:
        b = team_batch(sample, self.spec, self.config.critic_input, self.device)
        with torch.no_grad():  # the team's next actions from every agent's target actor
            next_a = [torch.tanh(t(o)) for t, o in zip(self.actor_targets, b.next_obs, strict=True)]
            x_next = torch.cat([b.next_context, torch.stack(next_a, dim=1).flatten(1)], dim=-1)
        x = torch.cat([b.context, b.actions.flatten(1)], dim=-1)
        critic_losses, actor_losses = [], []
        for i in range(self.spec.n_agents):
            critic_losses.append(self._critic_step(i, b, x, x_next))
            actor_losses.append(self._actor_step(i, b))
        self.updates += 1
        if self.updates % self.config.target_update_interval == 0:
            self._soft_update()
        return {
            "critic_loss": float(torch.stack(critic_losses).mean()),
            "actor_loss": float(torch.stack(actor_losses).mean()),
        }

    def _critic_step(self, i: int, b: TeamBatch, x: Tensor, x_next: Tensor) -> Tensor:
        c = self.config
        with torch.no_grad():
            next_q = self.critic_targets[i](x_next).squeeze(-1)
            y = b.reward[i] + c.gamma * (1.0 - b.done[i]) * next_q
        q = self.critics[i](x).squeeze(-1)
        loss = _masked_mean((q - y) ** 2, b.mask[i])
        _step(self.critic_opts[i], loss, [self.critics[i]], c.grad_clip)
        return loss.detach()

    def _actor_step(self, i: int, b: TeamBatch) -> Tensor:
        pre = self.actors[i](b.obs[i])
        mu = torch.tanh(pre)
        x_pi = torch.cat([b.context, _with_own(b.actions, i, mu)], dim=-1)
        with _frozen([self.critics[i]]):
            loss = -_masked_mean(self.critics[i](x_pi).squeeze(-1), b.mask[i])
        pg = loss.detach()
        loss = loss + self.config.action_reg * _masked_mean(pre.pow(2).mean(-1), b.mask[i])
        _step(self.actor_opts[i], loss, [self.actors[i]], self.config.grad_clip)
        return pg

    def _soft_update(self) -> None:
        targets = self.actor_targets + self.critic_targets
        for target, net in zip(targets, self.actors + self.critics, strict=True):
            polyak_update(target, net, self.config.tau)


class LoopMASAC:
    """Textbook MASAC: per agent an actor, twin critics, their targets, a temperature; loops."""

    def __init__(self, learner: MASAC) -> None:
        self.spec, self.config, self.device = learner.spec, learner.config, learner.device
        self.actors = _per_agent(learner.actor)
        self.critics1, self.critics2 = _per_agent(learner.critic1), _per_agent(learner.critic2)
        self.targets1 = [_target(m) for m in _per_agent(learner.critic1_target)]
        self.targets2 = [_target(m) for m in _per_agent(learner.critic2_target)]
        self.log_alphas = [
            a.detach().clone().requires_grad_(True) for a in learner.log_alpha.view(-1)
        ]
        self.target_entropy = learner.target_entropy
        c = self.config
        self.actor_opts = [_adam([m], c.actor_lr) for m in self.actors]
        self.critic_opts = [
            _adam([q1, q2], c.critic_lr)
            for q1, q2 in zip(self.critics1, self.critics2, strict=True)
        ]
        self.alpha_opts = [torch.optim.Adam([a], lr=c.alpha_lr) for a in self.log_alphas]
        self.generator = torch.Generator(device=self.device)
        self.generator.set_state(learner.generator.get_state())  # the same noise as ours
        self.updates = 0

    def _sample(self, actor: nn.Module, obs: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
        mean, log_std = actor(obs).chunk(2, dim=-1)
        log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
        u = mean + log_std.exp() * eps
        return torch.tanh(u), squashed_gaussian_log_prob(u, mean, log_std)

    def _noise(self, like: Tensor) -> Tensor:
        shape = (self.spec.n_agents, like.shape[1], self.spec.action_dim)
        return torch.randn(shape, generator=self.generator, device=self.device)

    def update(self, sample: Sample) -> Metrics:
        b = team_batch(sample, self.spec, self.config.critic_input, self.device)
        next_eps, eps = self._noise(b.obs), self._noise(b.obs)  # ours draws in this order
        with torch.no_grad():
            alphas = [a.exp() for a in self.log_alphas]
            nxt = [self._sample(*z) for z in zip(self.actors, b.next_obs, next_eps, strict=True)]
            next_a = torch.stack([a for a, _ in nxt], dim=1)
            x_next = torch.cat([b.next_context, next_a.flatten(1)], dim=-1)
        x = torch.cat([b.context, b.actions.flatten(1)], dim=-1)
        metrics: dict[str, list[Tensor]] = {"critic_loss": [], "actor_loss": [], "alpha": []}
        for i in range(self.spec.n_agents):
            metrics["critic_loss"].append(self._critic_step(i, b, x, x_next, nxt[i][1], alphas[i]))
            actor_loss, logp = self._actor_step(i, b, eps[i], alphas[i])
            metrics["actor_loss"].append(actor_loss)
            metrics["alpha"].append(self._alpha_step(i, b, logp))
        self.updates += 1
        if self.updates % self.config.target_update_interval == 0:
            self._soft_update()
        return {k: float(torch.stack(v).mean()) for k, v in metrics.items()}

    def _critic_step(
        self, i: int, b: TeamBatch, x: Tensor, x_next: Tensor, next_logp: Tensor, alpha: Tensor
    ) -> Tensor:
        c = self.config
        with torch.no_grad():
            next_q = torch.minimum(self.targets1[i](x_next), self.targets2[i](x_next))
            soft = next_q.squeeze(-1) - alpha * next_logp
            y = b.reward[i] + c.gamma * (1.0 - b.done[i]) * soft
        q1, q2 = self.critics1[i](x).squeeze(-1), self.critics2[i](x).squeeze(-1)
        loss = _masked_mean((q1 - y) ** 2, b.mask[i]) + _masked_mean((q2 - y) ** 2, b.mask[i])
        _step(self.critic_opts[i], loss, [self.critics1[i], self.critics2[i]], c.grad_clip)
        return loss.detach() / 2

    def _actor_step(self, i: int, b: TeamBatch, eps: Tensor, alpha: Tensor) -> tuple[Tensor, ...]:
        a, logp = self._sample(self.actors[i], b.obs[i], eps)
        x_pi = torch.cat([b.context, _with_own(b.actions, i, a)], dim=-1)
        critics = (self.critics1[i], self.critics2[i])
        with _frozen(critics):
            q_pi = torch.minimum(critics[0](x_pi), critics[1](x_pi)).squeeze(-1)
        loss = _masked_mean(alpha * logp - q_pi, b.mask[i])
        _step(self.actor_opts[i], loss, [self.actors[i]], self.config.grad_clip)
        return loss.detach(), logp.detach()

    def _alpha_step(self, i: int, b: TeamBatch, logp: Tensor) -> Tensor:
        log_alpha = self.log_alphas[i]
        if not self.config.learn_alpha:
            return log_alpha.detach().exp()
        loss = -_masked_mean(log_alpha * (logp + self.target_entropy), b.mask[i])
        alpha = log_alpha.detach().exp()  # before the step, as ours reports it
        self.alpha_opts[i].zero_grad(set_to_none=True)
        loss.backward()
        self.alpha_opts[i].step()
        return alpha

    def _soft_update(self) -> None:
        pairs = zip(self.targets1 + self.targets2, self.critics1 + self.critics2, strict=True)
        for target, online in pairs:
            polyak_update(target, online, self.config.tau)


@contextlib.contextmanager
def _frozen(modules: Sequence[nn.Module]) -> Iterator[None]:
    for m in modules:
        m.requires_grad_(False)
    try:
        yield
    finally:
        for m in modules:
            m.requires_grad_(True)


# ------------------------------------------------------------------ workload
def spec_5v5() -> TeamSpec:
    return team_spec(ScenarioConfig(), "red")


def random_buffer(spec: TeamSpec, capacity: int, seed: int = 0) -> ReplayBuffer:
    """A joint replay (both teams) filled with ``capacity`` random transitions."""
    a = spec.n_agents + spec.n_opponents
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(capacity, a, spec.obs_dim, spec.state_dim, spec.action_dim, seed=seed)

    def u(*shape: int) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, (capacity, *shape)).astype(np.float32)

    buf.add(
        {
            "obs": u(a, spec.obs_dim),
            "actions": u(a, spec.action_dim),
            "rewards": rng.normal(size=(capacity, a)).astype(np.float32),
            "next_obs": u(a, spec.obs_dim),
            "next_actions": u(a, spec.action_dim),
            "done": rng.random((capacity, a)) < 0.05,
            "active": rng.random((capacity, a)) < 0.9,
            "state": u(spec.state_dim),
            "next_state": u(spec.state_dim),
        }
    )
    return buf


def sample_pool(spec: TeamSpec, batch: int, pool: int = POOL, seed: int = 0) -> list[Sample]:
    buf = random_buffer(spec, max(2 * batch, 256), seed)
    rng = np.random.default_rng(seed + 1)
    return [buf.sample(batch, rng) for _ in range(pool)]


def make_pair(
    algorithm: str,
    mode: CriticInput,
    spec: TeamSpec,
    batch: int = BATCH,
    hidden: Sequence[int] = HIDDEN,
    device: torch.device | str = "cpu",
    seed: int = 0,
    precision: str = "float32",
    split: bool = False,
) -> tuple[OffPolicyLearner, Learner]:
    """Our learner of ``algorithm`` ("maddpg" / "masac") and its loop peer, holding the same
    initial weights (and, for MASAC, the same noise generator)."""
    kinds: dict[str, tuple[Any, Any, Any]] = {
        "maddpg": (MADDPGConfig, MADDPG, LoopMADDPG),
        "masac": (MASACConfig, MASAC, LoopMASAC),
    }
    if algorithm not in kinds:
        raise ValueError(f"unknown algorithm {algorithm!r}; expected one of {ALGORITHMS}")
    cfg_cls, cls, loop_cls = kinds[algorithm]
    cfg = cfg_cls(
        critic_input=mode,
        batch_size=batch,
        hidden=tuple(hidden),
        precision=precision,
        split_critic_input=split,
    )
    ours = cls(cfg, spec, seed=seed, device=device)
    return ours, loop_cls(ours)


# ------------------------------------------------------------------ flops
def mlp_flops(rows: int, dims: Sequence[tuple[int, int]], params: bool, inp: bool) -> int:
    """Matmul flops of one MLP pass on ``rows`` rows (see the module docstring's rule)."""
    fwd = sum(2 * rows * i * o for i, o in dims)
    first = 2 * rows * dims[0][0] * dims[0][1]
    weight_grads = fwd if params else 0
    input_grads = (fwd if inp else fwd - first) if (params or inp) else 0
    return fwd + weight_grads + input_grads


def update_flops(
    algorithm: str,
    spec: TeamSpec,
    mode: CriticInput,
    batch: int,
    hidden: Sequence[int],
    split: bool = False,
) -> int:
    """Matmul flops one update needs.  ``split``: the fused learner's actor step, whose
    critic pass (``agents.networks.forward_split``) forms the first layer's input gradient
    for the team's action columns only; the loop peer forms it for all D columns."""
    rows, twins = spec.n_agents * batch, 1 if algorithm == "maddpg" else 2
    act_out = spec.action_dim * (1 if algorithm == "maddpg" else 2)
    actor = layer_dims(spec.obs_dim, act_out, hidden)
    critic = layer_dims(spec.critic_dim(mode), 1, hidden)
    q_pi = mlp_flops(rows, critic, params=False, inp=True)  # Q of the policy's action
    if split:
        d, h = critic[0]
        q_pi -= 2 * rows * (d - spec.n_agents * spec.action_dim) * h
    return (
        mlp_flops(rows, actor, params=False, inp=False)  # next actions
        + twins * mlp_flops(rows, critic, params=False, inp=False)  # target critic(s)
        + twins * mlp_flops(rows, critic, params=True, inp=False)  # critic step
        + mlp_flops(rows, actor, params=True, inp=False)  # actor step
        + twins * q_pi
    )


# ------------------------------------------------------------------ timing
def timer(
    learner: Learner, pool: Sequence[Sample], device: torch.device, bf16: bool = False
) -> Callable[[], None]:
    """A step function: one update on the next batch of the pool (``bf16``: under autocast,
    for the loop peer; our learner's own ``precision`` needs none)."""
    state = {"k": 0}
    autocast = (
        (lambda: torch.autocast(device.type, dtype=torch.bfloat16))
        if bf16
        else contextlib.nullcontext
    )

    def step() -> None:
        with autocast():
            learner.update(pool[state["k"] % len(pool)])
        state["k"] += 1
        sync(device)

    return step


def time_chunk(step: Callable[[], None], seconds: float) -> tuple[int, float]:
    """Updates until ``seconds`` have passed (at least one); (updates, elapsed seconds)."""
    calls, start = 0, time.perf_counter()
    while True:
        step()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls, elapsed


@dataclass(frozen=True)
class Timing:
    seconds: float  # timed budget of each row, split into ``chunks`` turns
    warmup: float  # untimed seconds of each row before timing (after one first call)
    chunks: int = CHUNKS


def warm_up(step: Callable[[], None], warmup: float) -> float:
    """One first call (allocations, kernel selection), then ``warmup`` seconds; its time (s)."""
    start = time.perf_counter()
    step()
    first = time.perf_counter() - start
    if warmup > 0:
        time_chunk(step, warmup)
    return first


def measure_interleaved(
    steps: dict[str, Callable[[], None]], timing: Timing
) -> dict[str, dict[str, Any]]:
    """Time every step function in turns of ``seconds / chunks``; each keeps its best chunk.

    A chunk runs at least one update, so a kind whose first call is longer than a chunk gets
    fewer, longer chunks (down to one) instead of running past its budget; the others keep
    theirs.
    """
    first = {kind: warm_up(step, timing.warmup) for kind, step in steps.items()}
    n_chunks = {
        kind: max(1, min(timing.chunks, int(timing.seconds / max(t, 1e-9))))
        for kind, t in first.items()
    }
    timed: dict[str, list[tuple[int, float]]] = {k: [] for k in steps}
    for turn in range(max(n_chunks.values())):
        for kind, step in steps.items():
            if turn < n_chunks[kind]:
                timed[kind].append(time_chunk(step, timing.seconds / n_chunks[kind]))
    return {kind: summary(chunks) for kind, chunks in timed.items()}


def summary(chunks: Sequence[tuple[int, float]]) -> dict[str, Any]:
    rates = [calls / elapsed for calls, elapsed in chunks]
    best = max(rates)
    return {
        "chunks": len(chunks),
        "updates": sum(c for c, _ in chunks),
        "seconds": sum(e for _, e in chunks),
        "updates_per_s": best,
        "ms_per_update": 1e3 / best,
        "ms_per_update_median_chunk": 1e3 / float(np.median(rates)),
    }


def measure_case(
    algorithm: str,
    mode: CriticInput,
    spec: TeamSpec,
    pool: Sequence[Sample],
    hidden: Sequence[int],
    timing: Timing,
    device: torch.device,
    bf16: bool,
) -> list[dict[str, Any]]:
    """Rows fused / loop (/ fused_bf16 / loop_bf16) of one (algorithm, critic input)."""
    batch = len(pool[0]["obs"])
    ours, loop = make_pair(algorithm, mode, spec, batch, hidden, device)
    split, _ = make_pair(algorithm, mode, spec, batch, hidden, device, 1, split=True)
    steps = {
        "fused": timer(ours, pool, device),
        "fused_split": timer(split, pool, device),
        "loop": timer(loop, pool, device),
    }
    if bf16:
        pair = make_pair(algorithm, mode, spec, batch, hidden, device, 2, "bfloat16", True)
        steps["fused_bf16"] = timer(pair[0], pool, device)
        steps["loop_bf16"] = timer(pair[1], pool, device, bf16=True)
    results = measure_interleaved(steps, timing)
    rows = []
    for kind, r in results.items():
        split_kind = kind in ("fused_split", "fused_bf16")
        flops = update_flops(algorithm, spec, mode, batch, hidden, split=split_kind)
        rows.append(
            {
                "algorithm": algorithm,
                "critic": mode,
                "critic_in": spec.critic_dim(mode),
                "kind": kind,
                **r,
                "gflop_per_update": flops / 1e9,
                "gflops": r["updates_per_s"] * flops / 1e9,
            }
        )
    return rows


def time_team_batch(spec: TeamSpec, pool: Sequence[Sample], device: torch.device) -> float:
    """Best ms of ``team_batch`` (the data slicing both sides pay inside ``update``)."""
    best = float("inf")
    for k in range(10):
        t = time.perf_counter()
        team_batch(pool[k % len(pool)], spec, "all", device)
        best = min(best, time.perf_counter() - t)
    return 1e3 * best


def _ratio(algo: str, mode: str, name: str, value: float, target: float | None) -> dict:
    verdict = "" if target is None else ("PASS" if value >= target else "FAIL")
    row = {"algorithm": algo, "critic": mode, "name": name, "value": value}
    return row | {"target": target, "verdict": verdict}


def ratios(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (algorithm, critic input): the three targeted ratios against the float32 loop
    (the default learner, the split critic input, the fast recipe) and the two untargeted
    ones (the fast recipe against the loop at equal precision, and bfloat16 over float32)."""
    by = {(r["algorithm"], r["critic"], r["kind"]): r["updates_per_s"] for r in rows}
    wanted = (  # name, numerator, denominator, target
        ("fused/loop", "fused", "loop", TARGET),
        ("fused_split/loop", "fused_split", "loop", TARGET),
        ("fused_bf16/loop", "fused_bf16", "loop", TARGET),
        ("fused_bf16/loop_bf16", "fused_bf16", "loop_bf16", None),
        ("bf16/fp32", "fused_bf16", "fused_split", None),
    )
    cases = dict.fromkeys((algo, mode) for algo, mode, _ in by)
    return [
        _ratio(algo, mode, name, by[algo, mode, num] / by[algo, mode, den], target)
        for algo, mode in cases
        for name, num, den, target in wanted
        if (algo, mode, num) in by and (algo, mode, den) in by
    ]


def _reporter(progress: Callable[[str], None] | bool | None) -> Callable[[str], None]:
    if callable(progress):
        return progress
    if progress:
        return lambda msg: print(f"  {msg}", file=sys.stderr, flush=True)
    return lambda msg: None


def run(
    seconds: float = 2.0,
    warmup: float = 0.5,
    *,
    progress: Callable[[str], None] | bool | None = None,
    torch_threads: int | None = None,
    batch: int = BATCH,
    hidden: Sequence[int] = HIDDEN,
    chunks: int = CHUNKS,
    algorithms: Sequence[str] = ALGORITHMS,
    modes: Sequence[CriticInput] = MODES,
    bf16: bool = True,
    device: str | None = None,
    peak_size: int | None = None,
) -> dict[str, Any]:
    """Measure every (algorithm, critic input) case; the report as a JSON-ready dict.

    ``seconds`` is the timed budget of each row and ``warmup`` its untimed warm-up; the
    positional order and the ``progress`` / ``torch_threads`` keywords match
    ``benchmarks.run``'s call.
    """
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    say = _reporter(progress)
    dev = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    spec = spec_5v5()
    pool = sample_pool(spec, batch)
    size = peak_size or (8192 if dev.type == "cuda" else 2048)
    say(f"float32 matmul peak ({size}^3)")
    peak = matmul_peak(dev, size)
    peak_bf16 = matmul_peak(dev, size, dtype=torch.bfloat16) if bf16 else None
    rows: list[dict[str, Any]] = []
    for algorithm in algorithms:
        for mode in modes:
            say(f"{algorithm} critic={mode}")
            timing = Timing(seconds, warmup, chunks)
            rows += measure_case(algorithm, mode, spec, pool, hidden, timing, dev, bf16)
    return {
        "date": time.strftime("%Y-%m-%d"),
        "machine": machine(dev),
        "config": {
            "spec": spec.__dict__,
            "batch": batch,
            "hidden": list(hidden),
            "seconds": seconds,
            "warmup": warmup,
            "chunks": chunks,
        },
        "peak": {"size": size, "gflops": peak, "gflops_bf16": peak_bf16},
        "native_bf16": native_bfloat16(dev),
        "team_batch_ms": time_team_batch(spec, pool, dev),
        "rows": rows,
        "ratios": ratios(rows),
    }


def format_report(report: dict[str, Any]) -> str:
    m, cfg, peak = report["machine"], report["config"], report["peak"]
    head = (
        f"| {'algorithm':<9} | {'critic input':<12} | {'kind':<11} | {'updates/s':>9} "
        f"| {'ms/update':>9} | {'GFLOP/upd':>9} | {'GFLOP/s':>7} | {'% peak':>6} |"
    )
    lines = [
        f"Learner update (team of {cfg['spec']['n_agents']} of 10 learning), batch {cfg['batch']},"
        f" hidden {cfg['hidden']}, on {m['device']} ({m['device_name']}, "
        f"{m['torch_threads']} torch threads; native bfloat16: {report['native_bf16']})",
        f"matmul peak ({peak['size']}^3): float32 {peak['gflops']:.1f} GFLOP/s"
        + (f", bfloat16 {peak['gflops_bf16']:.1f}" if peak.get("gflops_bf16") else "")
        + f" (% peak: the row's own precision); team_batch (inside every update, all kinds): "
        f"{report['team_batch_ms']:.2f} ms",
        "",
        head,
        "|" + "|".join("-" * len(c) for c in head.split("|")[1:-1]) + "|",
    ]
    for r in report["rows"]:
        row_peak = peak["gflops_bf16"] if r["kind"].endswith("bf16") else peak["gflops"]
        lines.append(
            f"| {r['algorithm']:<9} | {r['critic'] + ' (' + str(r['critic_in']) + ')':<12} "
            f"| {r['kind']:<11} | {r['updates_per_s']:>9.2f} | {r['ms_per_update']:>9.1f} "
            f"| {r['gflop_per_update']:>9.2f} | {r['gflops']:>7.1f} "
            f"| {100 * r['gflops'] / row_peak:>5.1f}% |"
        )
    lines.append("")
    for q in report["ratios"]:
        target = f"target >= {q['target']:.0f}x  " if q["target"] else ""
        label = f"{q['algorithm']} {q['critic']} {q['name']}"
        lines.append(f"{label:<34} {q['value']:>6.2f}x  {target}{q['verdict']}")
    lines += [
        "",
        "Best of the timed chunks, rows interleaved. GFLOP/upd: matmul flops of one update,",
        "2*rows*in*out per layer forward, the same again for weight grads where parameters",
        "learn and for input grads where needed upstream (none into data; in the actor step's",
        "critic pass the loop forms all D input columns' gradient, the fused learner the action",
        "columns' only); rows = agents x batch. GFLOP/s = GFLOP/upd x updates/s.",
        "fused: the default learner; fused_split: split_critic_input=True; fused_bf16: that",
        "and precision='bfloat16' (autocast matmuls; float32 weights, optimiser and losses);",
        "loop_bf16: the loop under the same autocast. bf16/fp32 = fused_bf16 / fused_split.",
    ]
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="timed budget per row (s)")
    ap.add_argument("--warmup", type=float, default=0.5, help="warm-up per row (s)")
    ap.add_argument("--device", default=None, help="cpu / cuda (default: cuda if available)")
    ap.add_argument("--json", default=None, help="also write the report here")
    ap.add_argument("--torch-threads", type=int, default=None, help="torch threads (default: own)")
    ap.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 rows")
    return ap.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    report = run(
        args.seconds,
        args.warmup,
        progress=True,
        torch_threads=args.torch_threads,
        bf16=not args.no_bf16,
        device=args.device,
    )
    print(format_report(report))
    if args.json is not None:
        write_json(report, Path(args.json))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
