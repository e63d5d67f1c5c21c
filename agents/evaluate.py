"""Head-to-head evaluation: wins, draws and losses with confidence intervals, both sides.

    result = evaluate(policy_a, policy_b, cfg, episodes=100, seeds=(0, 1))

Each policy is an ``envs.policy.Policy``; trained teams play greedily through
``LearnerPolicy``.  With ``both_sides`` A plays red against B as blue and then blue against
B as red on the same spawns, so the map's red/blue asymmetry cancels (this needs equal team
sizes).  Counts are from A's point of view; intervals are Wilson score intervals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.learner import TeamLearner
from envs import core
from envs.config import ScenarioConfig
from envs.observations import ACTION_MIRROR, mirror_signs
from envs.policy import Policy, joint_actions
from envs.state import BattleState


class LearnerPolicy:
    """A trained team as a Policy: it acts on its observations, greedily unless ``explore``.

    Playing the side it did not train on (red spawns west, blue east), it sees the battle
    mirrored east-west and its roll commands are mirrored back, so a side swap tests the
    policy rather than its unfamiliarity with the other half of the map (``mirror=False``
    turns that off).
    """

    def __init__(self, learner: TeamLearner, *, explore: bool = False, mirror: bool = True) -> None:
        self.learner = learner
        self.explore = explore
        self.mirror = mirror

    def __call__(
        self, state: BattleState, cfg: ScenarioConfig, team: str, rng: np.random.Generator
    ) -> np.ndarray:
        n = cfg.n_red if team == "red" else cfg.n_blue
        if n != self.learner.spec.n_agents:
            raise ValueError(
                f"this policy controls {self.learner.spec.n_agents} UAVs; the {team} team has {n}"
            )
        flies = self.learner.spec.uav_types or ("default",) * n
        if cfg.team_types(team) != flies:
            raise ValueError(
                f"this policy flies UAVs of types {flies}; the {team} team's are "
                f"{cfg.team_types(team)}"
            )
        obs = core.observations(state, cfg)
        own = slice(0, cfg.n_red) if team == "red" else slice(cfg.n_red, cfg.n_agents)
        if not (self.mirror and team != self.learner.spec.team):
            return self.learner.act(obs[:, own], self.explore, rng)
        signs = mirror_signs(cfg.max_team, cfg.obs_k, cfg.type_features)
        return self.learner.act(obs[:, own] * signs, self.explore, rng) * ACTION_MIRROR


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class Tally:
    wins: int
    draws: int
    losses: int

    @property
    def episodes(self) -> int:
        return self.wins + self.draws + self.losses

    @property
    def win_rate(self) -> float:
        return self.wins / max(self.episodes, 1)

    def interval(self, what: str = "wins") -> tuple[float, float]:
        return wilson(getattr(self, what), self.episodes)

    def __add__(self, other: Tally) -> Tally:
        return Tally(self.wins + other.wins, self.draws + other.draws, self.losses + other.losses)

    def as_dict(self) -> dict[str, object]:
        return {
            "wins": self.wins,
            "draws": self.draws,
            "losses": self.losses,
            "episodes": self.episodes,
            "win_rate": self.win_rate,
            "win_rate_ci95": self.interval("wins"),
            "loss_rate_ci95": self.interval("losses"),
        }


@dataclass(frozen=True)
class EvalResult:
    as_red: Tally  # A playing red
    as_blue: Tally | None  # A playing blue (None without both_sides)

    @property
    def total(self) -> Tally:
        return self.as_red if self.as_blue is None else self.as_red + self.as_blue

    def as_dict(self) -> dict[str, object]:
        return {
            "as_red": self.as_red.as_dict(),
            "as_blue": None if self.as_blue is None else self.as_blue.as_dict(),
            "total": self.total.as_dict(),
        }


def play(red: Policy, blue: Policy, cfg: ScenarioConfig, episodes: int, seed: int) -> np.ndarray:
    """Outcomes (episodes, 2) of ``episodes`` battles played at once to their end."""
    return play_battles(red, blue, cfg, episodes, seed)[0]


def play_battles(
    red: Policy, blue: Policy, cfg: ScenarioConfig, episodes: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Outcomes (episodes, 2) int8 and team returns (episodes, 2) float64 of ``episodes``
    battles played at once to their end; a team's return sums its UAVs' rewards."""
    rng = np.random.default_rng(seed)
    state = core.reset(cfg, np.random.default_rng([seed, 7]), episodes)
    results = np.zeros((episodes, 2), dtype=np.int8)
    returns = np.zeros((episodes, 2), dtype=np.float64)
    live = np.arange(episodes)
    while live.size:
        actions = joint_actions(state, cfg, red, blue, rng)
        state, res = core.step(state, actions, cfg, autoreset=False)
        reward = res.reward.astype(np.float64)
        returns[live, 0] += reward[:, : cfg.n_red].sum(axis=1)
        returns[live, 1] += reward[:, cfg.n_red :].sum(axis=1)
        results[live[res.done]] = res.outcome[res.done]
        keep = ~res.done
        live, state = live[keep], state.take(keep)
    return results, returns


def _tally(outcomes: np.ndarray) -> Tally:
    return Tally(
        int((outcomes == 1).sum()), int((outcomes == 0).sum()), int((outcomes == -1).sum())
    )


def evaluate(
    policy_a: Policy,
    policy_b: Policy,
    cfg: ScenarioConfig,
    episodes: int = 100,
    seeds: tuple[int, ...] = (0,),
    *,
    both_sides: bool = True,
) -> EvalResult:
    """A against B for ``episodes`` battles per seed (per side with ``both_sides``)."""
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if both_sides and cfg.n_red != cfg.n_blue:
        raise ValueError(f"both_sides needs equal teams, got {cfg.n_red} red vs {cfg.n_blue} blue")
    as_red = Tally(0, 0, 0)
    as_blue = Tally(0, 0, 0) if both_sides else None
    for seed in seeds:
        as_red = as_red + _tally(play(policy_a, policy_b, cfg, episodes, seed)[:, 0])
        if as_blue is not None:
            as_blue = as_blue + _tally(play(policy_b, policy_a, cfg, episodes, seed)[:, 1])
    return EvalResult(as_red, as_blue)
