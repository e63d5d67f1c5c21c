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

__all__ = ["UAVSwarmParallelEnv", "attack_angle", "defend_angle", "env", "parallel_env"]

_OUTCOME_NAMES = {WIN: "win", LOSS: "loss", DRAW: "draw"}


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
        obs_box = spaces.Box(-1.0, 1.0, (self._tables.obs_dim,), np.float32)
        act_box = spaces.Box(-1.0, 1.0, (core.ACTION_DIM,), np.float32)
        self.observation_spaces = {a: obs_box for a in self.possible_agents}
        self.action_spaces = {a: act_box for a in self.possible_agents}
        self.state_space = spaces.Box(-1.0, 1.0, (self._tables.state_dim,), np.float32)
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
        joint = np.zeros((1, len(self.possible_agents), core.ACTION_DIM))
        for name, action in actions.items():
            i = self._index.get(name)
            if i is None:
                raise ValueError(f"unknown agent {name!r}; agents are {self.possible_agents}")
            a = np.asarray(action, dtype=np.float64)
            if a.shape != (core.ACTION_DIM,):
                raise ValueError(
                    f"action of agent {name} must have shape ({core.ACTION_DIM},), got {a.shape}"
                )
            joint[0, i] = a
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing actions for live agents {missing}")
        self._state, res = core.step(state, joint, self.config, autoreset=False)
        acting = self.agents
        obs = res.obs[0]
        reward = res.reward[0].tolist()
        term = res.terminated[0].tolist()
        trunc = res.truncated[0].tolist()
        terms = {k: v[0].tolist() for k, v in res.terms.items()}
        outcome = res.outcome[0].tolist() if res.done[0] else None
        kills = self._state.kills[0].tolist()
        n_red = self.config.n_red
        base = self._base_infos()
        infos = {}
        for name in acting:
            i = self._index[name]
            info = base[i]
            info["reward_terms"] = {k: v[i] for k, v in terms.items()}
            info["kills"] = kills[i]
            if outcome is not None:
                info["outcome"] = _OUTCOME_NAMES[outcome[0 if i < n_red else 1]]
            infos[name] = info
        self._last_shots = [
            (int(i), int(res.target[0, i]), bool(res.hit[0, i]))
            for i in np.flatnonzero(res.fired[0])
        ]
        self.agents = [a for a in acting if not (term[self._index[a]] or trunc[self._index[a]])]
        if self.render_mode == "human":
            self.render()
        return (
            {a: obs[self._index[a]] for a in acting},
            {a: reward[self._index[a]] for a in acting},
            {a: term[self._index[a]] for a in acting},
            {a: trunc[self._index[a]] for a in acting},
            infos,
        )

    def _base_infos(self) -> list[dict[str, Any]]:
        """Every agent's info fields that do not depend on the step's rewards."""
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
            for i in range(len(causes))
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
