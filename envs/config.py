"""Scenario configuration: every rule constant of the battle in one frozen, validated model.

Units are SI (metres, seconds, kilograms, newtons); angles are given in degrees here and
converted to radians once by the core.  ``docs/environment.md`` explains every field and
cites the paper's equations.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import annotated_types as at
from pydantic import Field, create_model, field_validator, model_validator

from envs.validation import FrozenModel

MAX_TEAM_SIZE = 64

# The scenario fields a UAV type may set for its own aircraft (``UavType``): airframe and
# speeds, turn limits, sensors and comms, jammer, weapons.  The rest of the rules (time,
# arena, jamming's error and detection, locking, collisions, rewards) hold for every UAV.
TYPE_FIELDS = (
    "mass",
    "max_thrust",
    "drag_coef",
    "v_min",
    "v_max",
    "v_init",
    "max_roll",
    "max_roll_rate",
    "radar_range",
    "comm_range",
    "jammer",
    "jam_range",
    "missiles",
    "attack_range",
    "attack_half_angle",
    "vulnerable_range",
    "vulnerable_half_angle",
    "p_hit",
    "p_hit_tail",
)
DEFAULT_TYPE = "default"  # the type of the UAVs of a team listed by count alone
TYPE_NAME = r"^[a-z][a-z0-9_-]{0,31}$"


class RewardConfig(FrozenModel):
    """Weights of the reward terms; each term is also reported on its own in infos."""

    kill: float = Field(10.0, ge=0.0, le=1e4, description="Reward per enemy shot down by the UAV")
    death: float = Field(10.0, ge=0.0, le=1e4, description="Penalty when the UAV is destroyed")
    win: float = Field(20.0, ge=0.0, le=1e4, description="Reward to a winning team's live UAVs")
    loss: float = Field(20.0, ge=0.0, le=1e4, description="Penalty to a losing team's live UAVs")
    draw: float = Field(0.0, ge=-1e4, le=1e4, description="Reward to live UAVs on a draw")
    advantage: float = Field(
        0.2, ge=0.0, le=1e3, description="Per-step weight of positional advantage minus threat"
    )
    closing: float = Field(
        0.05, ge=0.0, le=1e3, description="Per-step weight of closing speed on the nearest enemy"
    )
    boundary: float = Field(
        0.0,
        ge=0.0,
        le=1e3,
        description="Per-step penalty weight for flying within boundary_margin of the arena edge",
    )
    boundary_margin: float = Field(
        300.0,
        gt=0.0,
        le=1e6,
        description="Depth of the edge zone the boundary penalty grows in (m)",
    )
    lock: float = Field(
        0.0,
        ge=0.0,
        le=1e3,
        description="Reward per shot's lock, paid 1/lock_steps per step the lock grows",
    )
    shot: float = Field(
        0.0,
        ge=0.0,
        le=1e3,
        description="Reward per missile fired, times its hit probability minus shot_par",
    )
    shot_par: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="Hit probability a shot must beat for the shot term to pay (below: a cost)",
    )
    bait: float = Field(
        0.0,
        ge=0.0,
        le=1e3,
        description="Reward per missile fired at an enemy committed on one of the shooter's "
        "allies (that ally inside its attack zone, the ally's nose off it)",
    )
    zero_sum: bool = Field(
        False, description="Subtract the enemy team's reward so the two teams' sums cancel"
    )


class Squad(FrozenModel):
    """``count`` UAVs of the type named ``type`` in a team (``ScenarioConfig.red_team``)."""

    type: str = Field(
        description="Name of a type in ScenarioConfig.uav_types, or 'default' (the scenario's "
        "own rules)"
    )
    count: int = Field(ge=1, le=MAX_TEAM_SIZE, description="UAVs of this type in the team")


class ScenarioConfig(FrozenModel):
    """A battle scenario: team sizes, arena, kinematics, sensors, weapons and rewards."""

    # Teams
    n_red: int = Field(5, ge=1, le=MAX_TEAM_SIZE, description="Number of red UAVs")
    n_blue: int = Field(5, ge=1, le=MAX_TEAM_SIZE, description="Number of blue UAVs")
    uav_types: tuple[UavType, ...] = Field(
        (),
        description="Named UAV types, each setting some of the per-aircraft rules (speeds, turn "
        "limits, radar, comm, jammer, weapons); the fields it leaves out are the scenario's",
    )
    red_team: tuple[Squad, ...] = Field(
        (),
        description="Red as types and counts, in agent order (empty: n_red UAVs of the "
        "scenario's own rules, the type 'default'); n_red follows from the counts",
    )
    blue_team: tuple[Squad, ...] = Field((), description="Blue as types and counts, as red_team")

    # Time
    dt: float = Field(0.5, gt=0.0, le=5.0, description="Simulation step in seconds")
    max_steps: int = Field(100, ge=1, le=100_000, description="Steps before the time limit")
    timeout_rule: Literal["survivors", "draw"] = Field(
        "survivors",
        description="At the time limit: the team with more survivors wins, or always a draw",
    )

    # Arena and spawn
    arena_size: float = Field(
        3000.0, gt=0.0, le=1e6, description="Side of the square arena in metres, centred on 0"
    )
    spawn_depth: float = Field(
        400.0, gt=0.0, le=1e6, description="Depth of each team's spawn strip from its edge (m)"
    )
    spawn_margin: float = Field(
        600.0, ge=0.0, le=1e6, description="Distance of the spawn strips from the arena edges (m)"
    )
    spawn_heading_spread: float = Field(
        30.0, ge=0.0, le=180.0, description="Spawn heading noise around facing the enemy (deg)"
    )

    # Kinematics (paper eq. 2-3)
    mass: float = Field(10.0, gt=0.0, le=1e5, description="UAV mass in kg")
    max_thrust: float = Field(60.0, gt=0.0, le=1e7, description="Maximum driving force in N")
    drag_coef: float = Field(
        0.00375, ge=0.0, le=10.0, description="Quadratic drag k in dv/dt = F/m - k v^2 (1/m)"
    )
    v_min: float = Field(15.0, gt=0.0, le=1000.0, description="Minimum airspeed in m/s")
    v_max: float = Field(40.0, gt=0.0, le=1000.0, description="Maximum airspeed in m/s")
    v_init: float = Field(25.0, gt=0.0, le=1000.0, description="Airspeed at spawn in m/s")
    max_roll: float = Field(30.0, gt=0.0, lt=90.0, description="Roll limit in degrees (eq. 3)")
    max_roll_rate: float = Field(
        30.0, gt=0.0, le=720.0, description="Roll rate at a full roll command in deg/s"
    )
    gravity: float = Field(9.81, gt=0.0, le=100.0, description="Gravity in m/s^2")

    # Sensing and communication
    radar_range: float = Field(800.0, gt=0.0, le=1e6, description="Radar radius d_r in metres")
    comm_range: float = Field(
        700.0, ge=0.0, le=1e6, description="In-team communication radius d_s in metres"
    )

    # Jamming
    jammer: bool = Field(True, description="The UAV carries a jammer it can switch on")
    jam_range: float = Field(
        400.0, ge=0.0, le=1e6, description="Interference radius d_in of an active jammer (m)"
    )
    jam_range_error: float = Field(
        0.5, ge=0.0, le=0.95, description="Jammed range is true range times 1 +/- this, uniform"
    )
    jam_detect_range: float = Field(
        1200.0, ge=0.0, le=1e6, description="Range at which enemies detect an active jammer (m)"
    )
    jam_hit_factor: float = Field(
        0.3, ge=0.0, le=1.0, description="Hit probability multiplier for a jammed shooter"
    )

    # Weapons (paper Fig. 1-2)
    attack_range: float = Field(350.0, gt=0.0, le=1e6, description="Attack zone radius d_ac (m)")
    attack_half_angle: float = Field(
        30.0, gt=0.0, le=180.0, description="Attack zone half-angle theta_ac on the nose (deg)"
    )
    vulnerable_range: float = Field(
        400.0, gt=0.0, le=1e6, description="Vulnerable zone radius d_de (m)"
    )
    vulnerable_half_angle: float = Field(
        45.0, gt=0.0, le=180.0, description="Vulnerable zone half-angle theta_de on the tail (deg)"
    )
    lock_steps: int = Field(
        3, ge=1, le=1000, description="Consecutive steps a target must stay in the attack zone"
    )
    missiles: int = Field(2, ge=0, le=1000, description="Missiles per UAV")
    p_hit: float = Field(0.4, ge=0.0, le=1.0, description="Hit probability of a normal shot")
    p_hit_tail: float = Field(
        0.85, ge=0.0, le=1.0, description="Hit probability from the target's vulnerable zone"
    )
    collision_radius: float = Field(
        10.0, ge=0.0, le=1e4, description="Two UAVs closer than this collide and are destroyed"
    )

    # Actions
    action_mode: Literal["roll_rate", "heading"] = Field(
        "roll_rate",
        description="What the first action commands: the roll rate (paper eq. 3), or a heading "
        "offset off the nose (times 180 deg) that an autopilot turns onto",
    )

    # Observations
    slot_order: Literal["index", "nearest"] = Field(
        "index",
        description="Order of each UAV's ally and enemy observation slots: by UAV index, or "
        "by range with the nearest first",
    )

    obs_k: int | None = Field(
        None,
        ge=1,
        le=MAX_TEAM_SIZE,
        description="Observe only the nearest k allies and k enemies (None: every UAV has a "
        "slot); at most the larger team",
    )

    rewards: RewardConfig = Field(
        default_factory=RewardConfig,
        description="Reward weights: red's, and blue's too unless blue_rewards is set",
    )
    blue_rewards: RewardConfig | None = Field(
        None, description="Blue's own reward weights; None: the same as rewards"
    )

    @model_validator(mode="before")
    @classmethod
    def _sizes_from_counts(cls, data: Any) -> Any:
        """A team given as types and counts has the counts' sum as its size."""
        if not isinstance(data, dict):
            return data
        data = dict(data)
        for team, size in (("red_team", "n_red"), ("blue_team", "n_blue")):
            squads = data.get(team) or ()
            if not squads or size in data:
                continue
            counts = [s.count if isinstance(s, Squad) else s.get("count") for s in squads]
            if all(isinstance(c, int) and c >= 1 for c in counts):  # else count's own error
                data[size] = sum(counts)
        return data

    @field_validator("uav_types")
    @classmethod
    def _unique_types(cls, types: tuple[UavType, ...]) -> tuple[UavType, ...]:
        names = [t.name for t in types]
        for k, name in enumerate(names):
            if name == DEFAULT_TYPE:
                raise ValueError(
                    f"uav_types[{k}].name must not be {DEFAULT_TYPE!r}: that is the type of a "
                    "team given by count alone"
                )
            if names.index(name) != k:
                raise ValueError(f"uav_types[{k}].name {name!r} is already the name of a type")
        return types

    @model_validator(mode="after")
    def _check_consistency(self) -> ScenarioConfig:
        for where, rules in self._resolved_types():
            _check_rules(rules, where)
        known = [DEFAULT_TYPE] + [t.name for t in self.uav_types]
        for team, size in (("red_team", "n_red"), ("blue_team", "n_blue")):
            squads = getattr(self, team)
            for k, squad in enumerate(squads):
                if squad.type not in known:
                    raise ValueError(
                        f"{team}[{k}].type must be one of the uav_types {known}, got {squad.type!r}"
                    )
            total = sum(s.count for s in squads)
            if squads and total != getattr(self, size):
                raise ValueError(
                    f"{size} must equal the sum of {team}'s counts ({total}), got "
                    f"{getattr(self, size)}"
                )
        # The two strips face each other across the arena's middle: at least a spawn gap
        # apart, so that no red and blue UAV can start close enough to collide on step 1.
        most = (self.arena_size - self.spawn_gap) / 2
        if self.spawn_margin + self.spawn_depth > most:
            raise ValueError(
                f"spawn_margin + spawn_depth must be at most (arena_size - spawn_gap) / 2 "
                f"({most:g} m: the two teams' strips {self.spawn_gap:g} m apart), got "
                f"{self.spawn_margin + self.spawn_depth:g}"
            )
        if self.obs_k is not None and self.obs_k > self.max_team:
            raise ValueError(
                f"obs_k must be at most the larger team ({self.max_team}), got {self.obs_k}"
            )
        if self.blue_rewards is not None and self.blue_rewards.zero_sum != self.rewards.zero_sum:
            raise ValueError(
                f"blue_rewards.zero_sum must equal rewards.zero_sum ({self.rewards.zero_sum}): "
                f"a zero-sum battle is zero-sum for both teams, got {self.blue_rewards.zero_sum}"
            )
        for field in ("n_red", "n_blue"):
            n, most = getattr(self, field), self.max_spawn_count
            if n > most:
                raise ValueError(
                    f"{field} must be at most {most} for this arena: the spawn strip "
                    f"({self.spawn_width:g} m by {self.spawn_depth:g} m) places no more UAVs "
                    f"{self.spawn_gap:g} m apart (collision_radius + 2 v_max dt), got {n}"
                )
        return self

    def _resolved_types(self) -> list[tuple[str, dict[str, Any]]]:
        """(where, the rules of every aircraft field) of the scenario and of each type."""
        own = {f: getattr(self, f) for f in TYPE_FIELDS}
        out = [("", own)]
        for k, t in enumerate(self.uav_types):
            out.append((f"uav_types[{k}] ({t.name}): ", {**own, **t.overrides()}))
        return out

    def type_rules(self, name: str) -> dict[str, Any]:
        """Every aircraft field (``TYPE_FIELDS``) of the type ``name`` (or ``"default"``)."""
        own = {f: getattr(self, f) for f in TYPE_FIELDS}
        if name == DEFAULT_TYPE:
            return own
        for t in self.uav_types:
            if t.name == name:
                return {**own, **t.overrides()}
        raise ValueError(
            f"type must be {DEFAULT_TYPE!r} or one of the uav_types "
            f"{[t.name for t in self.uav_types]}, got {name!r}"
        )

    def team_types(self, team: str) -> tuple[str, ...]:
        """The type name of each UAV of ``team``, in agent order."""
        squads = self.red_team if team == "red" else self.blue_team
        size = self.n_red if team == "red" else self.n_blue
        if not squads:
            return (DEFAULT_TYPE,) * size
        return tuple(s.type for s in squads for _ in range(s.count))

    @property
    def agent_types(self) -> tuple[str, ...]:
        """The type name of every UAV, red then blue (A,)."""
        return self.team_types("red") + self.team_types("blue")

    @property
    def type_names(self) -> tuple[str, ...]:
        """The types flying in this scenario: ``"default"`` first if a team has UAVs of the
        scenario's own rules, then the ``uav_types`` some team uses, in declaration order."""
        used = set(self.agent_types)
        names = [DEFAULT_TYPE] + [t.name for t in self.uav_types]
        return tuple(n for n in names if n in used)

    @property
    def type_features(self) -> int:
        """One-hot type columns per UAV in observations and the global state: one per type
        flying, none when a single type does (every default scenario)."""
        n = len(self.type_names)
        return n if n > 1 else 0

    def team_rewards(self, team: str) -> RewardConfig:
        """The reward weights of ``team`` ("red" or "blue")."""
        if team not in ("red", "blue"):
            raise ValueError(f"team must be 'red' or 'blue', got {team!r}")
        return self.blue_rewards if team == "blue" and self.blue_rewards else self.rewards

    @property
    def spawn_width(self) -> float:
        """Length of each team's spawn strip along y (m)."""
        return self.arena_size - 2.0 * self.spawn_margin

    @property
    def top_speed(self) -> float:
        """The largest v_max of any UAV flying."""
        return max(self.type_rules(n)["v_max"] for n in self.type_names)

    @property
    def spawn_gap(self) -> float:
        """Least distance between two UAVs of a team at spawn: no first step can collide them."""
        return self.collision_radius + 2.0 * self.top_speed * self.dt

    @property
    def max_spawn_count(self) -> int:
        """The largest team the spawn strip places ``spawn_gap`` apart (``spawn_layers``)."""
        per_row = max(int(self.spawn_width // self.spawn_gap), 1)
        rows = max(int(self.spawn_depth // self.spawn_gap), 1)
        return per_row * rows

    def spawn_layers(self, n: int) -> int:
        """Rows of the spawn grid for a team of ``n``: the fewest whose bands along y are at
        least ``spawn_gap`` wide (one row up to ``spawn_width / spawn_gap`` UAVs)."""
        per_row = max(int(self.spawn_width // self.spawn_gap), 1)
        return max(-(-n // per_row), 1)

    @property
    def n_agents(self) -> int:
        return self.n_red + self.n_blue

    @property
    def max_team(self) -> int:
        return max(self.n_red, self.n_blue)


def _check_rules(rules: dict[str, Any], where: str) -> None:
    """The cross-field rules of one aircraft (the scenario's own, or a type's resolved)."""
    v_min, v_max, v_init = rules["v_min"], rules["v_max"], rules["v_init"]
    if v_min > v_max:
        raise ValueError(f"{where}v_min must be at most v_max ({v_max}), got {v_min}")
    if not v_min <= v_init <= v_max:
        raise ValueError(
            f"{where}v_init must be between v_min ({v_min}) and v_max ({v_max}), got {v_init}"
        )
    if rules["attack_range"] > rules["radar_range"]:
        raise ValueError(
            f"{where}attack_range must be at most radar_range ({rules['radar_range']}): a lock "
            f"needs the UAV's own radar, got {rules['attack_range']}"
        )


_BOUNDS = {at.Ge: "ge", at.Gt: "gt", at.Le: "le", at.Lt: "lt"}


def _type_field(name: str) -> Any:
    """A ``UavType`` field: the scenario field's type and range, default None (unset)."""
    info = ScenarioConfig.model_fields[name]
    bounds = {}
    for item in info.metadata:
        for kind, key in _BOUNDS.items():
            if isinstance(item, kind):
                bounds[key] = getattr(item, key)
    annotation: Any = info.annotation
    return (annotation | None, Field(None, description=info.description, **bounds))


class _TypeBase(FrozenModel):
    name: str = Field(pattern=TYPE_NAME, description="The type's name, e.g. 'fighter'")

    def overrides(self) -> dict[str, Any]:
        """The aircraft fields this type sets (the others are the scenario's)."""
        return {f: getattr(self, f) for f in TYPE_FIELDS if getattr(self, f) is not None}


# Each aircraft field of the scenario, with its range, optional (None: the scenario's value):
# built from ScenarioConfig's own fields so that a type's ranges cannot drift from them.
if TYPE_CHECKING:
    UavType = _TypeBase
else:
    UavType = create_model(
        "UavType",
        __base__=_TypeBase,
        __doc__="A named kind of UAV: the aircraft rules it sets, the scenario's for the rest.",
        **{f: _type_field(f) for f in TYPE_FIELDS},
    )
ScenarioConfig.model_rebuild()


# The mixed swarm of the preset ``mixed-5v5`` (docs/environment.md, "UAV types"): fighters of
# the default rules, an electronic-warfare aircraft with a wider jamming bubble and one
# missile, slower; a scout with a long radar and comm range, no weapons and no jammer,
# faster and more agile.
MIXED_TYPES = tuple(
    UavType.model_validate(t)
    for t in (
        {"name": "fighter"},
        {"name": "ew", "jam_range": 700.0, "missiles": 1, "v_max": 35.0},
        {
            "name": "scout",
            "radar_range": 1400.0,
            "comm_range": 1200.0,
            "missiles": 0,
            "jammer": False,
            "v_max": 50.0,
            "max_thrust": 94.0,
            "max_roll": 40.0,
        },
    )
)
MIXED_TEAM = (
    Squad(type="fighter", count=3),
    Squad(type="ew", count=1),
    Squad(type="scout", count=1),
)


def mixed_5v5(**fields: Any) -> ScenarioConfig:
    """Both teams 3 fighters, 1 electronic-warfare aircraft and 1 scout (``MIXED_TYPES``);
    ``fields`` set any other scenario field."""
    return ScenarioConfig(
        uav_types=MIXED_TYPES, red_team=MIXED_TEAM, blue_team=MIXED_TEAM, **fields
    )
