"""Fixed-length trajectory segments for the on-policy learners, and what is computed on them.

    recorder = SegmentRecorder("red", spec, steps=32)
    recorder.act(obs, state, step)            # before the simulator steps: what the team did
    recorder.outcome(reward, done, active)    # after it: what came of it
    if recorder.full: segment = recorder.finish(last_values, version)

A segment holds T consecutive steps of every battle of one rollout loop for one team, with
what the behaviour policy knew when it acted: the raw actions it sampled, their
log-probabilities and its value estimates, so that the learner can take the PPO ratio
against the policy that really acted, however stale it is (``docs/agents.md``).  Battles
reset in place inside a segment (``done`` marks each UAV's last step of an episode), and a
UAV that is down does not act (``active`` is 0 there and nothing is learned from it).

Arrays are time-major ``(T, B, n, ...)``; the functions below are pure and vectorised over
battles and UAVs, looping only over the T steps GAE runs backwards through.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from agents.batch import TeamSpec


@dataclass(frozen=True)
class ActStep:
    """One step of a team's behaviour policy over B battles."""

    actions: np.ndarray  # (B, n, 3) float32, what the simulator takes
    raw: np.ndarray  # (B, n, 3) float32, the sample: turn and thrust unclipped, jammer 0/1
    log_prob: np.ndarray  # (B, n) float32, log pi(raw) under the acting weights
    value: np.ndarray  # (B, n) float32, the value estimate, in reward units


@dataclass(frozen=True)
class Segment:
    """T steps of B battles for one team (time-major), as its behaviour policy played them."""

    team: str
    version: int  # the weight version that acted (Ray); 0 in the single-process trainer
    obs: np.ndarray  # (T, B, n, O) float32, the team's observations
    state: np.ndarray  # (T, B, S) float32, the global state (centralized values)
    raw: np.ndarray  # (T, B, n, 3) float32
    log_prob: np.ndarray  # (T, B, n) float32
    value: np.ndarray  # (T, B, n) float32
    reward: np.ndarray  # (T, B, n) float32, the simulator's per-UAV rewards
    done: np.ndarray  # (T, B, n) bool, the UAV's episode ended with this step
    active: np.ndarray  # (T, B, n) bool, the UAV was alive and acted
    last_value: np.ndarray  # (B, n) float32, value of the observation after step T
    # (T, B, n, 3) float32: what the team's teacher rung would have done (its env actions),
    # only for a learner with a ``teacher``
    teacher: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def battles(self) -> int:
        return int(self.obs.shape[1])

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by field name (for checkpoints)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in META}
        return {k: v for k, v in out.items() if v is not None}

    @classmethod
    def from_arrays(cls, team: str, version: int, arrays: dict[str, np.ndarray]) -> Segment:
        return cls(team=team, version=version, **arrays)


META = ("team", "version")
_STEP_FIELDS = ("obs", "state", "raw", "log_prob", "value")
_OUTCOME_FIELDS = ("reward", "done", "active")


class SegmentRecorder:
    """Collects one team's steps until a segment of ``steps`` is complete."""

    def __init__(self, team: str, spec: TeamSpec, steps: int) -> None:
        self.team = team
        self.spec = spec
        self.steps = steps
        # ``teacher`` joins the rows with a segment's first step when it is labelled
        self.rows: dict[str, list[np.ndarray]] = self._empty()

    @staticmethod
    def _empty() -> dict[str, list[np.ndarray]]:
        return {k: [] for k in _STEP_FIELDS + _OUTCOME_FIELDS}

    @property
    def starting(self) -> bool:
        """No step of the next segment is recorded yet."""
        return not self.rows["obs"]

    @property
    def labelled(self) -> bool:
        """Whether the segment in progress carries the teacher rung's labels: fixed by its
        first step, so a segment is labelled at every step or at none."""
        return "teacher" in self.rows

    @property
    def recorded(self) -> int:
        """Steps whose outcome is in."""
        return len(self.rows["reward"])

    @property
    def full(self) -> bool:
        return self.recorded >= self.steps

    def act(
        self,
        obs: np.ndarray,
        state: np.ndarray,
        step: ActStep,
        teacher: np.ndarray | None = None,
    ) -> None:
        """Before a simulator step: the team's observations (B, n, O), the global state
        (B, S), what its behaviour policy did and, for a learner with a teacher, what the
        teacher rung would have done (B, n, 3).  The first step decides whether the segment
        is labelled; a later step that differs is refused."""
        if not self.starting and (teacher is not None) != self.labelled:
            raise RuntimeError(
                f"segment of team {self.team} is {'' if self.labelled else 'un'}labelled by "
                "its first step: every step must be"
            )
        for key, value in (
            ("obs", obs),
            ("state", state),
            ("raw", step.raw),
            ("log_prob", step.log_prob),
            ("value", step.value),
        ):
            self.rows[key].append(np.asarray(value, dtype=np.float32))
        if teacher is not None:
            self.rows.setdefault("teacher", []).append(np.asarray(teacher, dtype=np.float32))

    def outcome(self, reward: np.ndarray, done: np.ndarray, active: np.ndarray) -> None:
        """After the step: the team's rewards, ends of episode and who acted, each (B, n)."""
        if len(self.rows["obs"]) != self.recorded + 1:
            raise RuntimeError("SegmentRecorder.outcome needs a matching act() before it")
        self.rows["reward"].append(np.asarray(reward, dtype=np.float32))
        self.rows["done"].append(np.asarray(done, dtype=bool))
        self.rows["active"].append(np.asarray(active, dtype=bool))

    def finish(self, last_value: np.ndarray, version: int = 0) -> Segment:
        """The complete segment, with the value of the observation after its last step; the
        recorder starts the next one empty."""
        if not self.full:
            raise RuntimeError(f"segment has {self.recorded} of {self.steps} steps")
        arrays = {k: np.stack(v) for k, v in self.rows.items()}
        self.rows = self._empty()
        return Segment.from_arrays(
            self.team, version, {**arrays, "last_value": np.asarray(last_value, np.float32)}
        )

    # -- checkpoints: a segment in progress is part of an exact resume --------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        return {k: np.stack(v) for k, v in self.rows.items() if v}

    def load_state_dict(self, arrays: dict[str, np.ndarray]) -> None:
        keys = [*_STEP_FIELDS, *_OUTCOME_FIELDS, *(["teacher"] if "teacher" in arrays else [])]
        self.rows = {k: list(arrays[k]) if k in arrays else [] for k in keys}


def team_rewards(reward: np.ndarray, active: np.ndarray, share: float) -> np.ndarray:
    """Each UAV's reward (..., n) with ``share`` of it replaced by the team's mean reward over
    the UAVs that acted (OpenAI Five's team spirit); 0 for UAVs that did not act."""
    live = active.astype(np.float32)
    if share == 0.0:
        return reward * live
    mean = (reward * live).sum(axis=-1, keepdims=True) / np.maximum(
        live.sum(axis=-1, keepdims=True), 1.0
    )
    return ((1.0 - share) * reward + share * mean) * live


def gae(
    reward: np.ndarray,
    value: np.ndarray,
    done: np.ndarray,
    active: np.ndarray,
    last_value: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalized advantage estimates and returns (T, B, n) of a segment (Schulman 2016).

    ``A_t = delta_t + gamma lam (1 - done_t) A_{t+1}`` with
    ``delta_t = r_t + gamma (1 - done_t) V_{t+1} - V_t``; ``V_T`` is ``last_value``.  An
    episode's end (a UAV shot down, or its battle decided or timed out) is terminal: the
    observation carries the time left, and the time limit decides the battle.  Steps where
    the UAV did not act get 0 and carry nothing across.
    """
    steps = reward.shape[0]
    adv = np.zeros(reward.shape, dtype=np.float64)
    running = np.zeros(reward.shape[1:], dtype=np.float64)
    next_value = last_value.astype(np.float64)
    for t in range(steps - 1, -1, -1):
        keep = 1.0 - done[t].astype(np.float64)
        delta = reward[t] + gamma * keep * next_value - value[t]
        running = np.where(active[t], delta + gamma * lam * keep * running, 0.0)
        adv[t] = running
        next_value = value[t].astype(np.float64)
    returns = adv + value
    return adv.astype(np.float32), returns.astype(np.float32)
