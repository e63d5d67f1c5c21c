"""What every team learner shares: acting, weights for workers, checkpoints, optimiser steps.

A learner owns one team.  Its whole interface to the rest of the system is
``act(obs, explore, rng)``, ``get_weights()`` / ``set_weights()`` (what a rollout worker needs
to act) and ``state_dict()`` / ``load_state_dict()`` (everything, for checkpoints), plus how
it learns, which it declares in ``learns_from``:

  ``"replay"``    off-policy (MADDPG, MASAC: ``agents.offpolicy``): ``update(sample)`` on a
                  batch drawn from the joint replay, as often as the run's cadence says
  ``"segments"``  on-policy (MAPPO, IPPO: ``agents.ppo``): ``learn(segments)`` on fresh
                  fixed-length trajectory segments, each consumed once

The trainers (``agents.trainer`` in one process, ``services.runtime.coordinator`` on Ray)
route data by that declaration and need nothing else of an algorithm.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from torch import Tensor, nn

from agents.batch import TeamSpec
from agents.networks import StackedMLP

DataPath = Literal["replay", "segments"]


class TrainingDiverged(RuntimeError):
    """A loss or gradient became NaN or infinite; the update was not applied."""


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def native_bfloat16(device: torch.device) -> bool:
    """Whether ``device`` runs bfloat16 matmuls natively (a GPU, or a CPU with AMX/AVX512-BF16).

    Elsewhere torch converts and falls back, and a bfloat16 update is several times slower
    than a float32 one (``benchmarks/RESULTS.md``).
    """
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    cpu = torch.cpu
    checks = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")  # private; may move
    return any(bool(getattr(cpu, name, lambda: False)()) for name in checks)


def clip_grad_per_agent(module: nn.Module, max_norm: float) -> Tensor:
    """Clip each agent's gradient norm separately; returns the norms before clipping (n,).

    A stacked module's parameters all lead with the agent axis, so agent i's gradient is the
    i-th slice of each; a shared module is one network and is clipped as a whole.
    """
    if isinstance(module, nn.ModuleList):  # e.g. MASAC's twin critics: each on its own
        return torch.stack([clip_grad_per_agent(m, max_norm) for m in module]).amax(dim=0)
    grads = [p.grad for p in module.parameters() if p.grad is not None]
    if isinstance(module, StackedMLP):
        sq = sum(g.pow(2).flatten(1).sum(dim=1) for g in grads)
        norms = torch.as_tensor(sq).sqrt()
        if max_norm > 0:
            scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
            for g in grads:
                g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))
        return norms
    norm = torch.nn.utils.clip_grad_norm_(
        module.parameters(), max_norm if max_norm > 0 else math.inf
    )
    return norm.reshape(1)


class TeamLearner:
    """Base class: subclasses build ``self.actor`` (and whatever else they train)."""

    config: Any  # the algorithm's typed config (agents.config, agents.ppo_config)
    actor: nn.Module
    learns_from: ClassVar[DataPath]
    # Config fields that shape the networks: a checkpoint that differs in one is refused.
    structural: ClassVar[tuple[str, ...]] = ("hidden",)

    def __init__(
        self,
        config: Any,
        spec: TeamSpec,
        *,
        seed: int = 0,
        device: torch.device | str | None = None,
    ) -> None:
        self.config = config
        self.spec = spec
        self.device = torch.device(device) if device is not None else default_device()
        self.updates = 0  # gradient updates done
        self.env_steps = 0  # environment steps the trainer reported (for schedules)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self._build()
        self.precision_note: str | None = None  # why the chosen precision may be a poor fit
        precision = getattr(config, "precision", "float32")
        if precision == "bfloat16" and not native_bfloat16(self.device):
            self.precision_note = (
                f"precision='bfloat16' on {self.device.type} without native bfloat16 "
                "(no AMX or AVX512-BF16): updates run several times slower than float32"
            )
            warnings.warn(self.precision_note, RuntimeWarning, stacklevel=2)

    def _build(self) -> None:
        raise NotImplementedError

    # -- acting -----------------------------------------------------------------------
    def act(self, obs: np.ndarray, explore: bool, rng: np.random.Generator) -> np.ndarray:
        """Actions (B, n, 3) in [-1, 1] for the team's observations (B, n, O)."""
        x = torch.as_tensor(
            np.ascontiguousarray(obs.swapaxes(0, 1)), dtype=torch.float32, device=self.device
        )
        with torch.no_grad():
            out = self._act(x, explore, rng)
        return out.transpose(0, 1).cpu().numpy()

    def _act(self, obs: Tensor, explore: bool, rng: np.random.Generator) -> Tensor:
        raise NotImplementedError

    def greedy_module(self) -> nn.Module:
        """The team's deterministic policy as a standalone module, agent-major:
        observations (n, B, O) in, actions (n, B, 3) in [-1, 1] out (for ONNX export)."""
        raise NotImplementedError

    def stacked_greedy(self, others: Sequence[TeamLearner]) -> nn.Module | None:
        """The greedy policies of ``others`` (learners of this kind and shape) as ONE module
        over a leading member axis: (K, n, B, O) in, (K, n, B, 3) out, member k acting on
        its own rows; None where the networks cannot be stacked so (a league then maps
        their ``greedy_module``s with ``torch.func.vmap``)."""
        return None

    def observe_env_steps(self, steps: int) -> None:
        self.env_steps += int(steps)

    # -- optimisation -------------------------------------------------------------------
    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        """The update's forward passes: bfloat16 matmuls under autocast, or plain float32."""
        enabled = getattr(self.config, "precision", "float32") == "bfloat16"
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=enabled)

    def _backward(self, loss: Tensor) -> None:
        """Backward outside autocast (as torch advises): each op runs in its forward's dtype."""
        with torch.autocast(self.device.type, enabled=False):
            loss.backward()

    def _step(
        self, loss: Tensor, optimizer: torch.optim.Optimizer, module: nn.Module, what: str
    ) -> float:
        """Backward, per-agent clip, NaN guard, optimiser step; returns the mean grad norm."""
        if not torch.isfinite(loss):
            raise TrainingDiverged(f"{what} loss is {loss.item()} at update {self.updates}")
        optimizer.zero_grad(set_to_none=True)
        self._backward(loss)
        norms = clip_grad_per_agent(module, self.config.grad_clip)
        if not torch.isfinite(norms).all():
            raise TrainingDiverged(f"{what} gradient is not finite at update {self.updates}")
        optimizer.step()
        return float(norms.mean())

    # -- weights and checkpoints --------------------------------------------------------
    def acting_modules(self) -> dict[str, nn.Module]:
        """What a rollout worker needs to act (its ``get_weights``): the actors."""
        return {"actor": self.actor}

    def get_weights(self) -> dict[str, np.ndarray]:
        """The acting modules' weights (and buffers) as numpy arrays, keyed ``module.name``."""
        return {
            f"{name}.{k}": v.detach().cpu().numpy()
            for name, m in self.acting_modules().items()
            for k, v in m.state_dict().items()
        }

    def set_weights(self, weights: dict[str, np.ndarray]) -> None:
        for name, m in self.acting_modules().items():
            prefix = f"{name}."
            m.load_state_dict(
                {
                    k[len(prefix) :]: torch.as_tensor(v)
                    for k, v in weights.items()
                    if k.startswith(prefix)
                }
            )

    def modules(self) -> dict[str, nn.Module]:
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        return {
            "algorithm": self.config.algorithm,
            "config": self.config.model_dump(mode="json"),
            "spec": self.spec.__dict__,
            "modules": {k: m.state_dict() for k, m in self.modules().items()},
            "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()},
            "extra": self._extra_state(),
            "updates": self.updates,
            "env_steps": self.env_steps,
            "generator": self.generator.get_state(),
        }

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    @classmethod
    def any_size(cls, config: Any) -> bool:
        """Whether no parameter of this config's networks depends on the team sizes, so one
        set of weights runs any team size (``load_weights``)."""
        return False

    def _check_networks(self, state: dict[str, Any]) -> None:
        """Refuse a checkpoint of another algorithm or network shape (``structural``)."""
        mine = self.config.algorithm
        if state.get("algorithm") != mine:
            raise ValueError(
                f"checkpoint is for algorithm {state.get('algorithm')!r}, this learner is {mine!r}"
            )
        saved = state.get("config", {})
        current = self.config.model_dump(mode="json")
        for key in self.structural:
            if key in saved and saved[key] != current[key]:
                raise ValueError(
                    f"checkpoint has {key}={saved[key]!r}, this learner has {current[key]!r}"
                )

    def load_weights(self, state: dict[str, Any]) -> None:
        """Only the networks of a checkpoint made for other team sizes: for a learner whose
        weights fit any size (``any_size``), e.g. a 5 vs 5 team acting at 20 vs 20.  The
        optimisers, counters and random stream stay this learner's own."""
        if not self.any_size(self.config):
            raise ValueError(
                f"{self.config.algorithm} networks with these settings depend on the team "
                "sizes; only a size-independent network (MAPPO or IPPO with network='slots') "
                "loads into another team size"
            )
        self._check_networks(state)
        for k, m in self.modules().items():
            m.load_state_dict(state["modules"][k])

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a checkpoint; refuses one made for another algorithm, scenario size or
        network shape (``structural`` fields)."""
        self._check_networks(state)
        saved_spec: Any = state.get("spec")
        try:  # fields added since (slot_order) read with their default
            saved_spec = type(self.spec)(**saved_spec).__dict__
        except TypeError:
            pass  # not a spec of this kind: compared as written, and refused below
        if saved_spec != self.spec.__dict__:
            raise ValueError(
                f"checkpoint was made for team {state.get('spec')}, "
                f"this learner is for {self.spec.__dict__}"
            )
        for k, m in self.modules().items():
            m.load_state_dict(state["modules"][k])
        for k, o in self.optimizers().items():
            o.load_state_dict(state["optimizers"][k])
        self._load_extra_state(state.get("extra", {}))
        self.updates = int(state["updates"])
        self.env_steps = int(state["env_steps"])
        self.generator.set_state(state["generator"])
