"""UAV swarm confrontation: N red vs M blue fixed-wing UAVs (PettingZoo ParallelEnv and AEC).

| | |
|---|---|
| Import | ``from envs.uav_swarm import parallel_env, env`` |
| Agents | ``red_0 .. red_{N-1}``, ``blue_0 .. blue_{M-1}``; N, M in [1, 64], 5 vs 5 by default |
| Actions | ``Box(-1, 1, (3,), float32)``: roll-rate command, thrust command, jammer (on if > 0) |
| Observations | ``Box(-1, 1, (obs_dim,), float32)``, obs_dim = 10 + 7 (K-1) + 9 K, K = max(N, M): own state, allies in the comm component, enemies in the team picture (range corrupted when jammed), missiles and time left; with T > 1 UAV types, T one-hot type columns more for itself and each slot |
| State | ``Box(-1, 1, ((10 + T) (N + M) + 1,), float32)``: every UAV's true state (and type) and the time left |
| Rewards | kill, death, win/loss/draw, positional advantage, closing speed (weights in ``RewardConfig``, each term in ``infos[agent]["reward_terms"]``); optionally zero-sum between teams |
| Termination | a UAV is terminated when destroyed (missile, collision, leaving the arena) and every UAV when one team is wiped out; live UAVs are truncated at ``max_steps`` (100) |
| Outcome | ``infos[agent]["outcome"]``: ``"win"``, ``"loss"``, ``"draw"`` on the final step, ``None`` before; at the step limit the team with more survivors wins (``timeout_rule``) |
| Infos | also ``type`` (the UAV's type name, ``"default"`` without ``uav_types``), ``kills``, ``death_cause``, ``jammed`` and ``adjacency`` (the (N+M) x (N+M) comm link matrix, shared by all agents) |
| Arguments | any field of ``envs.config.ScenarioConfig`` as a keyword, plus ``render_mode`` |
| Render modes | ``"rgb_array"`` (an RGB frame) and ``"human"`` (a pygame window) |

Conventions: x east, y north, heading from north clockwise in (-180, 180] degrees; positive roll
turns right.  Everything is specified in ``docs/environment.md``.  This class only converts
between PettingZoo's dicts and the batched core (``envs.core``) with one battle.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from envs import core
from envs.config import ScenarioConfig
from envs.geometry import attack_angle, defend_angle
from envs.render import draw_frame
from envs.rewards import DRAW, LOSS, WIN
from envs.state import DEATH_CAUSES, BattleState

__all__ = ["UAVSwarmParallelEnv", "UnitBox", "attack_angle", "defend_angle", "env", "parallel_env"]

_OUTCOME_NAMES = {WIN: "win", LOSS: "loss", DRAW: "draw"}


class UnitBox(spaces.Box):
    """``Box(-1, 1, shape, float32)`` whose ``sample`` draws what ``Box.sample`` draws (the
    same uniform numbers from the same generator) at a fraction of its cost: a user's loop
    samples every agent's action every step, and ``Box.sample`` spends most of its time
    sorting coordinates into bounded and unbounded ones, which a box bounded everywhere
    does not need (``benchmarks/bench_env.py``, the ``*_sampled`` rows)."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        super().__init__(-1.0, 1.0, shape, np.float32)

    def sample(self, mask: None = None, probability: None = None) -> np.ndarray:
        if mask is not None or probability is not None:  # refused by Box, in its words
            return super().sample(mask, probability)
        # Scalar bounds: the same numbers as the arrays of -1 and 1 (exact in float32), without
        # the checks numpy runs on array bounds.
        return self.np_random.uniform(-1.0, 1.0, self.shape).astype(self.dtype)


class UAVSwarmParallelEnv(ParallelEnv):
    metadata: dict[str, Any] = {
        "name": "uav_swarm_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, render_mode: str | None = None, **config: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.config = ScenarioConfig(**config)
        self.render_mode = render_mode
        self._tables = core.tables(self.config)
        self._types = self.config.agent_types
        self.possible_agents = list(self._tables.names)
        self.agents: list[str] = []
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        obs_box = UnitBox((self._tables.obs_dim,))
        act_box = UnitBox((core.ACTION_DIM,))
        self.observation_spaces = {a: obs_box for a in self.possible_agents}
        self.action_spaces = {a: act_box for a in self.possible_agents}
        self.state_space = UnitBox((self._tables.state_dim,))
        self._rng = np.random.default_rng()
        self._state: BattleState | None = None
        self._last_shots: list[tuple[int, int, bool]] = []
        self._window: Any = None

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    @property
    def battle_state(self) -> BattleState:
        """The batched-core state (one battle) behind this environment."""
        if self._state is None:
            raise RuntimeError("call reset() before using the environment")
        return self._state

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._state = core.reset(self.config, self._rng, 1)
        self.agents = list(self.possible_agents)
        self._last_shots = []
        obs = core.observations(self._state, self.config)[0]
        base = self._base_infos()
        infos = {a: base[i] for a, i in self._index.items()}
        if self.render_mode == "human":
            self.render()
        return {a: obs[i] for a, i in self._index.items()}, infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        state = self.battle_state
        if not self.agents:
            raise RuntimeError("the battle is over: call reset() before stepping again")
        joint = self._joint(actions)
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for live agents {missing}")
        self._state, res = core.step(state, joint, self.config, autoreset=False)
        acting = self.agents
        rows = [self._index[a] for a in acting]
        obs = res.obs[0]
        reward = res.reward[0].tolist()
        term = res.terminated[0].tolist()
        trunc = res.truncated[0].tolist()
        terms = {k: v[0].tolist() for k, v in res.terms.items()}
        outcome = res.outcome[0].tolist() if res.done[0] else None
        kills = self._state.kills[0].tolist()
        n_red = self.config.n_red
        infos = {}
        for name, i, info in zip(acting, rows, self._base_infos(rows), strict=True):
            info["reward_terms"] = {k: v[i] for k, v in terms.items()}
            info["kills"] = kills[i]
            if outcome is not None:
                info["outcome"] = _OUTCOME_NAMES[outcome[0 if i < n_red else 1]]
            infos[name] = info
        self._last_shots = [
            (int(i), int(res.target[0, i]), bool(res.hit[0, i]))
            for i in np.flatnonzero(res.fired[0])
        ]
        self.agents = [a for a, i in zip(acting, rows, strict=True) if not (term[i] or trunc[i])]
        if self.render_mode == "human":
            self.render()
        pairs = list(zip(acting, rows, strict=True))
        return (
            {a: obs[i] for a, i in pairs},
            {a: reward[i] for a, i in pairs},
            {a: term[i] for a, i in pairs},
            {a: trunc[i] for a, i in pairs},
            infos,
        )

    def _joint(self, actions: dict[str, Any]) -> np.ndarray:
        """The agents' actions as the core's (1, A, 3) array (zero for agents not in it)."""
        rows = [self._index.get(name, -1) for name in actions]
        if -1 in rows:
            name = next(n for n, i in zip(actions, rows, strict=True) if i < 0)
            raise ValueError(f"unknown agent {name!r}; agents are {self.possible_agents}")
        joint = np.zeros((1, len(self.possible_agents), core.ACTION_DIM))
        try:  # one conversion for the usual dict of (3,) arrays
            values = np.asarray(list(actions.values()), dtype=np.float64)
        except (TypeError, ValueError):  # ragged or not numbers: the loop below names whose
            values = None
        if values is not None and values.shape == (len(rows), core.ACTION_DIM):
            joint[0, rows] = values
            return joint
        for name, action in actions.items():
            a = np.asarray(action, dtype=np.float64)
            if a.shape != (core.ACTION_DIM,):
                raise ValueError(
                    f"action of agent {name} must have shape ({core.ACTION_DIM},), got {a.shape}"
                )
        return joint  # no actions at all

    def _base_infos(self, rows: list[int] | None = None) -> list[dict[str, Any]]:
        """The info fields that do not depend on the step's rewards, of the agents ``rows``
        (every agent by default)."""
        s = self.battle_state
        causes, jammed, adjacency = s.death_cause[0].tolist(), s.jammed[0].tolist(), s.adjacency[0]
        n_red, types = self.config.n_red, self._types
        return [
            {
                "team": "red" if i < n_red else "blue",
                "type": types[i],
                "outcome": None,
                "death_cause": DEATH_CAUSES[causes[i]],
                "jammed": jammed[i],
                "adjacency": adjacency,
            }
            for i in (range(len(causes)) if rows is None else rows)
        ]

    def state(self) -> np.ndarray:
        return core.global_states(self.battle_state, self.config)[0]

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        frame = draw_frame(self.battle_state, self.config, shots=self._last_shots)
        if self.render_mode == "rgb_array":
            return frame
        self._show(frame)
        return None

    def _show(self, frame: np.ndarray) -> None:
        import pygame  # only the "human" mode needs a window

        if self._window is None:
            pygame.init()
            self._window = pygame.display.set_mode(frame.shape[1::-1])
            pygame.display.set_caption("UAV swarm confrontation")
        pygame.event.pump()
        surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self._window.blit(surface, (0, 0))
        pygame.display.flip()

    def close(self) -> None:
        if self._window is not None:
            import pygame

            pygame.display.quit()
            self._window = None


def parallel_env(**config: Any) -> UAVSwarmParallelEnv:
    """The ParallelEnv; keywords are ``ScenarioConfig`` fields plus ``render_mode``."""
    return UAVSwarmParallelEnv(**config)


def env(**config: Any) -> AECEnv:
    """The AEC form of the same environment (PettingZoo's conversion of the parallel one)."""
    return parallel_to_aec(parallel_env(**config))
