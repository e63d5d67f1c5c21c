"""Team controllers: a learner that trains, or a fixed policy (scripted rung, frozen checkpoint).

A controller turns the team's observations (or, for scripted play, the battle state) into
its actions.  ``build_controller`` makes one from a run's ``TeamConfig``; ``ALGORITHMS``
names each learning algorithm's config and learner class, the one table the rest of the
system dispatches on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from agents import checkpoint
from agents.batch import TeamSpec
from agents.config import MADDPGConfig, MASACConfig
from agents.learner import TeamLearner
from agents.maddpg import MADDPG
from agents.masac import MASAC
from agents.ppo import IPPO, MAPPO, PPOLearner
from agents.ppo_config import IPPOConfig, MAPPOConfig
from agents.run_config import FrozenTeam, LeagueTeam, ScriptedTeam, TeamConfig
from envs import core
from envs.config import ScenarioConfig
from envs.policy import Policy
from envs.state import BattleState


def team_spec(cfg: ScenarioConfig, team: str) -> TeamSpec:
    tb = core.tables(cfg)
    n, m = (cfg.n_red, cfg.n_blue) if team == "red" else (cfg.n_blue, cfg.n_red)
    return TeamSpec(
        team=team,
        first=0 if team == "red" else cfg.n_red,
        n_agents=n,
        n_opponents=m,
        obs_dim=tb.obs_dim,
        state_dim=tb.state_dim,
        slot_order=cfg.slot_order,
        action_mode=cfg.action_mode,
        obs_k=cfg.obs_k,
        type_names=cfg.type_names,
        uav_types=() if cfg.type_names == ("default",) else cfg.team_types(team),
    )


def team_seed(run_seed: int, team: str) -> int:
    """The seed of a team's networks. Every copy of a team (the trainer's learner, a Ray
    learner actor, each rollout worker's acting copy) uses it, so all start from the same
    weights."""
    return run_seed + 10 + (0 if team == "red" else 1)


AlgorithmConfig = MADDPGConfig | MASACConfig | MAPPOConfig | IPPOConfig

# algorithm name -> (its typed config, its learner)
ALGORITHMS: dict[str, tuple[type[Any], type[TeamLearner]]] = {
    "maddpg": (MADDPGConfig, MADDPG),
    "masac": (MASACConfig, MASAC),
    "mappo": (MAPPOConfig, MAPPO),
    "ippo": (IPPOConfig, IPPO),
}


def make_learner(
    algorithm_config: AlgorithmConfig,
    spec: TeamSpec,
    *,
    seed: int,
    device: torch.device | str | None = None,
) -> TeamLearner:
    _, cls = ALGORITHMS[algorithm_config.algorithm]
    return cls(algorithm_config, spec, seed=seed, device=device)


@dataclass
class Controller:
    """One team's decision maker; ``learner`` is set when the team trains."""

    team: str
    spec: TeamSpec
    learner: TeamLearner | None = None
    actor: TeamLearner | None = None  # a frozen learner used for acting only
    policy: Policy | None = None  # a scripted rung
    scripted: ScriptedTeam | None = None  # the rung's config, whose strength may ramp
    teacher: Policy | None = None  # the rung that labels a learner's states (``teacher``)
    league: Any = None  # an agents.league.LeaguePlayer: each battle against a pool member

    @property
    def learns(self) -> bool:
        return self.learner is not None

    @property
    def on_policy(self) -> PPOLearner | None:
        """The learner when it learns from trajectory segments (MAPPO, IPPO), else None."""
        return self.learner if isinstance(self.learner, PPOLearner) else None

    def follow_run(self, env_steps: int) -> None:
        """Follow the run's environment steps: a scripted rung's strength curriculum."""
        rung = self.scripted
        if rung is None or rung.strength_start is None:
            return
        strength = rung.strength_at(env_steps)
        if getattr(self.policy, "strength", None) != strength:
            from envs.scripted import make_policy

            self.policy = make_policy(rung.name, strength)

    def act(
        self,
        obs: np.ndarray,
        state: BattleState,
        cfg: ScenarioConfig,
        rng: np.random.Generator,
        explore: bool,
    ) -> np.ndarray:
        """Team actions (B, n, 3); ``obs`` is the joint observation (B, A, O)."""
        if self.policy is not None:
            return self.policy(state, cfg, self.team, rng)
        if self.league is not None:
            return self.league.act(obs, state, rng)
        net = self.learner if self.learner is not None else self.actor
        assert net is not None
        return net.act(obs[:, self.spec.own], explore and self.learns, rng)

    def labels_due(self) -> bool:
        """Whether the team's states need its teacher's labels now: a learner with a teacher
        rung whose imitation weight has not decayed to 0 at the learner's environment steps
        (which follow the run's: ``follow_run``, ``observe_env_steps``)."""
        if self.teacher is None or self.learner is None:
            return False
        return self.learner.config.teacher_weight_at(self.learner.env_steps) > 0.0

    def teach(
        self, state: BattleState, cfg: ScenarioConfig, rng: np.random.Generator
    ) -> np.ndarray:
        """The teacher's actions (B, n, 3) in the team's states; zeros without a teacher."""
        if self.teacher is None:
            return np.zeros((state.alive.shape[0], self.spec.n_agents, self.spec.action_dim))
        return self.teacher(state, cfg, self.team, rng)


# Scenario fields that change what a team's observations or actions mean at equal sizes.
MEANINGS = {
    "slot_order": "the observation slots would mean other UAVs",
    "action_mode": "its turn actions would mean another command",
    "obs_k": "its observation slots would hold other UAVs",
    "type_names": "its observations' type columns would name other UAV types",
    "uav_types": "its UAVs would be other aircraft",
}


def load_frozen(team_cfg: FrozenTeam, spec: TeamSpec, device: Any = None) -> TeamLearner:
    """The saved team's learner, checked to fit this team's size and observations.

    A team whose networks fit any size (``TeamLearner.any_size``: MAPPO or IPPO with
    ``network="slots"``) also plays a team of another size or another nearest-k, e.g.
    trained at 5 vs 5 and flown at 20 vs 20 (``resized_spec``); any other team must match
    the sizes it was trained at."""
    payload = checkpoint.load(team_cfg.checkpoint)
    saved = payload.get("teams", {}).get(team_cfg.team)
    if saved is None:
        raise ValueError(
            f"checkpoint {team_cfg.checkpoint} has no trained {team_cfg.team} team "
            f"(teams with learners: {sorted(k for k, v in payload.get('teams', {}).items() if v)})"
        )
    if saved.get("algorithm") not in ALGORITHMS:
        raise ValueError(
            f"checkpoint {team_cfg.checkpoint} holds a team of algorithm "
            f"{saved.get('algorithm')!r}; known: {sorted(ALGORITHMS)}"
        )
    config_cls, learner_cls = ALGORITHMS[saved["algorithm"]]
    algo_cfg = config_cls(**saved["config"])
    saved_spec = TeamSpec(**saved["spec"])  # fields newer than the checkpoint: their defaults
    sizes = (saved_spec.n_agents, saved_spec.obs_dim)
    resized = learner_cls.any_size(algo_cfg) and (
        (*sizes, saved_spec.n_opponents) != (spec.n_agents, spec.obs_dim, spec.n_opponents)
    )
    if sizes != (spec.n_agents, spec.obs_dim) and not resized:
        raise ValueError(
            f"checkpoint {team_cfg.checkpoint} holds a {saved_spec.n_agents}-UAV team with "
            f"{saved_spec.obs_dim} observations; this run's {spec.team} team has "
            f"{spec.n_agents} UAVs with {spec.obs_dim} (only a team trained with "
            "network='slots' plays another size)"
        )
    # Resized, the slots hold more or fewer UAVs and each UAV its own type: what they mean
    # (the order, the turn command, the type columns) must still agree.
    resizable = ("obs_k", "uav_types")
    for field, why in MEANINGS.items():
        if resized and field in resizable:
            continue
        if getattr(saved_spec, field) != getattr(spec, field):
            raise ValueError(
                f"checkpoint {team_cfg.checkpoint} was trained with {field}="
                f"{getattr(saved_spec, field)!r}; this run's scenario has {field}="
                f"{getattr(spec, field)!r} ({why})"
            )
    if resized:
        learner = make_learner(algo_cfg, resized_spec(spec, saved_spec.team), seed=0, device=device)
        learner.load_weights(saved)
    else:
        learner = make_learner(algo_cfg, saved_spec, seed=0, device=device)
        learner.load_state_dict(saved)
    for module in learner.modules().values():
        module.requires_grad_(False)
    return learner


def resized_spec(spec: TeamSpec, trained_as: str) -> TeamSpec:
    """``spec``'s sizes for a team trained as ``trained_as``: it still plays as that side
    (``LearnerPolicy`` mirrors it onto the other), with this team's sizes and types."""
    first = 0 if trained_as == "red" else spec.n_opponents
    return replace(spec, team=trained_as, first=first)


def check_league(league: LeagueTeam, main: TeamLearner, spec: TeamSpec) -> None:
    """Refuse a frozen member that cannot stand in the main team's pool: another team
    size or observations, another algorithm, or other networks (``structural`` fields)."""
    for k, member in enumerate(league.frozen):
        where = f"blue.frozen[{k}].checkpoint"
        try:
            learner = load_frozen(FrozenTeam(checkpoint=member.checkpoint, team=member.team), spec)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None
        if learner.config.algorithm != main.config.algorithm:
            raise ValueError(
                f"{where} holds a {learner.config.algorithm} team; the league's main team is "
                f"{main.config.algorithm}"
            )
        for key in main.structural:
            theirs, mine = getattr(learner.config, key), getattr(main.config, key)
            if theirs != mine:
                raise ValueError(f"{where} has {key}={theirs!r}; the main team has {mine!r}")


def check_league_run(run: Any) -> None:
    """``check_league`` for a run's config before anything starts (a RunConfig whose blue is
    a league); ValueError names the member."""
    if run.league is None or not run.league.frozen:
        return
    cfg = run.scenario
    main = make_learner(run.red.config, team_spec(cfg, "red"), seed=0, device="cpu")
    check_league(run.league, main, team_spec(cfg, "blue"))


def snapshot_builder(
    algorithm_config: AlgorithmConfig, spec: TeamSpec, device: Any = None
) -> Callable[[dict[str, np.ndarray]], TeamLearner]:
    """Makes a frozen, acting-only learner from a learner's acting weights (``get_weights``):
    how a league's snapshots of the learning team play."""

    def build(weights: dict[str, np.ndarray]) -> TeamLearner:
        copy = make_learner(algorithm_config, spec, seed=0, device=device)
        copy.set_weights(weights)
        for module in copy.modules().values():
            module.requires_grad_(False)
        return copy

    return build


def league_controller(
    league: LeagueTeam,
    cfg: ScenarioConfig,
    main: Controller,
    n_battles: int,
    device: Any = None,
    *,
    check: bool = True,
) -> Controller:
    """Blue as an opponent pool around the learning red ``main`` (``agents.league``).

    ``check`` refuses unfit frozen members first (a run's start); a rollout worker joining a
    run later skips it: a member whose file has gone since is the book's to drop.
    """
    from agents.league import LeaguePlayer

    spec = team_spec(cfg, "blue")
    learner = main.learner
    assert learner is not None
    if check:
        check_league(league, learner, spec)
    build = snapshot_builder(learner.config, learner.spec, device)

    def frozen(member_id: str) -> TeamLearner:
        member = league.frozen[int(member_id.split(":")[1])]
        return load_frozen(FrozenTeam(checkpoint=member.checkpoint, team=member.team), spec)

    player = LeaguePlayer(cfg, spec, learner, build, frozen, n_battles)
    return Controller("blue", spec, league=player)


def build_controller(
    team_cfg: TeamConfig, cfg: ScenarioConfig, team: str, *, seed: int, device: Any = None
) -> Controller:
    spec = team_spec(cfg, team)
    if isinstance(team_cfg, LeagueTeam):
        raise ValueError("a league is built around its main team: use league_controller")
    if team_cfg.kind in ALGORITHMS:
        from envs.scripted import make_policy

        algo = team_cfg.config  # type: ignore[union-attr]
        teacher = getattr(algo, "teacher", None)  # the off-policy learners' option
        return Controller(
            team,
            spec,
            learner=make_learner(algo, spec, seed=seed, device=device),
            teacher=None if teacher is None else make_policy(teacher),
        )
    if isinstance(team_cfg, ScriptedTeam):
        from envs.scripted import make_policy

        policy = make_policy(team_cfg.name, team_cfg.strength_at(0))
        return Controller(team, spec, policy=policy, scripted=team_cfg)
    assert isinstance(team_cfg, FrozenTeam)
    return Controller(team, spec, actor=load_frozen(team_cfg, spec, device))
