"""Scenario configuration: every rule constant of the battle in one frozen, validated model.

Units are SI (metres, seconds, kilograms, newtons); angles are given in degrees here and
converted to radians once by the core.  ``docs/environment.md`` explains every field and
cites the paper's equations.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from envs.validation import FrozenModel

MAX_TEAM_SIZE = 64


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
    zero_sum: bool = Field(
        False, description="Subtract the enemy team's reward so the two teams' sums cancel"
    )


class ScenarioConfig(FrozenModel):
    """A battle scenario: team sizes, arena, kinematics, sensors, weapons and rewards."""

    # Teams
    n_red: int = Field(5, ge=1, le=MAX_TEAM_SIZE, description="Number of red UAVs")
    n_blue: int = Field(5, ge=1, le=MAX_TEAM_SIZE, description="Number of blue UAVs")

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

    @model_validator(mode="after")
    def _check_consistency(self) -> ScenarioConfig:
        if self.v_min > self.v_max:
            raise ValueError(f"v_min must be at most v_max ({self.v_max}), got {self.v_min}")
        if not self.v_min <= self.v_init <= self.v_max:
            raise ValueError(
                f"v_init must be between v_min ({self.v_min}) and v_max ({self.v_max}), "
                f"got {self.v_init}"
            )
        if self.attack_range > self.radar_range:
            raise ValueError(
                f"attack_range must be at most radar_range ({self.radar_range}): a lock needs "
                f"the UAV's own radar, got {self.attack_range}"
            )
        if self.spawn_margin + self.spawn_depth > self.arena_size / 2:
            raise ValueError(
                f"spawn_margin + spawn_depth must be at most arena_size / 2 "
                f"({self.arena_size / 2}), got {self.spawn_margin + self.spawn_depth}"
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
    def spawn_gap(self) -> float:
        """Least distance between two UAVs of a team at spawn: no first step can collide them."""
        return self.collision_radius + 2.0 * self.v_max * self.dt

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
