"""Replay storage for MADDPG / MASAC: a preallocated numpy ring buffer of joint transitions.

One transition is one battle-step of all ``A = n_red + n_blue`` agents, both teams together, so
a centralised critic of either team samples time-aligned data of friends and opponents. Every
field is one preallocated array with a leading capacity axis (``np.zeros``: pages are committed
lazily, so resident memory grows as the buffer fills):

=============  ==========  =======  ==========================================================
field          shape       dtype    meaning
=============  ==========  =======  ==========================================================
obs            (A, O)      float32  observation the agent acted on
actions        (A, 3)      float32  action taken
rewards        (A,)        float32  reward of the step
next_obs       (A, O)      float32  observation at the end of the step (``final_obs``)
next_actions   (A, 3)      float32  joint action actually taken at the next step
done           (A,)        bool     the agent's episode is over after the step
active         (A,)        bool     the agent was alive at the start of the step and acted
state          (S,)        float32  global state at the start of the step
next_state     (S,)        float32  global state at the end of the step (before any reset)
teacher        (A, 3)      float32  only with ``teacher=True``: the action a learner's teacher
                                    rung would have taken (``LearnerConfig.teacher``)
=============  ==========  =======  ==========================================================

``add`` inserts a chunk of N transitions with at most two slice copies per field. Sampling is
uniform with replacement, or proportional prioritised (Schaul et al. 2016) through a sum-tree
held in one numpy array and descended for the whole batch at once. See ``docs/replay.md``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

import numpy as np

DEFAULT_CAPACITY = 1_000_000
FLOAT_FIELDS = ("obs", "actions", "rewards", "next_obs", "next_actions", "state", "next_state")
BOOL_FIELDS = ("done", "active")
FIELDS = FLOAT_FIELDS + BOOL_FIELDS
_DIMS = ("n_agents", "obs_dim", "state_dim", "action_dim")


def field_specs(
    n_agents: int, obs_dim: int, state_dim: int, action_dim: int = 3, teacher: bool = False
) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Per-transition shape and dtype of every field (no leading capacity axis)."""
    a, f4, b1 = n_agents, np.dtype(np.float32), np.dtype(np.bool_)
    specs = {
        "obs": ((a, obs_dim), f4),
        "actions": ((a, action_dim), f4),
        "rewards": ((a,), f4),
        "next_obs": ((a, obs_dim), f4),
        "next_actions": ((a, action_dim), f4),
        "done": ((a,), b1),
        "active": ((a,), b1),
        "state": ((state_dim,), f4),
        "next_state": ((state_dim,), f4),
    }
    if teacher:
        specs["teacher"] = ((a, action_dim), f4)
    return specs


def _check_int(name: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_float(name: str, value: object, low: float, high: float) -> float:
    if isinstance(value, int | float | np.floating) and not isinstance(value, bool):
        if low <= float(value) <= high:
            return float(value)
    raise ValueError(f"{name} must be a number in [{low}, {high}], got {value!r}")


class ReplayBuffer:
    """Ring buffer of joint transitions, optionally with proportional prioritised sampling."""

    def __init__(
        self,
        capacity: int,
        n_agents: int,
        obs_dim: int,
        state_dim: int,
        action_dim: int = 3,
        *,
        prioritized: bool = False,
        alpha: float = 0.6,
        beta: float = 0.4,
        seed: int | None = None,
        teacher: bool = False,
    ) -> None:
        self._capacity = _check_int("capacity", capacity, 1)
        dims = [
            _check_int(k, v, 1)
            for k, v in zip(_DIMS, (n_agents, obs_dim, state_dim, action_dim), strict=True)
        ]
        self.n_agents, self.obs_dim, self.state_dim, self.action_dim = dims
        self.prioritized = bool(prioritized)
        self._alpha = _check_float("alpha", alpha, 0.0, 1.0)
        self.beta = _check_float("beta", beta, 0.0, 1.0)
        self._rng = np.random.default_rng(seed)
        self.teacher = bool(teacher)
        self._specs = field_specs(
            self.n_agents, self.obs_dim, self.state_dim, self.action_dim, self.teacher
        )
        self._data = {k: np.zeros((self._capacity, *s), d) for k, (s, d) in self._specs.items()}
        self._pos = 0
        self._size = 0
        self._max_priority = 1.0
        # Sum-tree: node 1 is the root, node i has children 2i and 2i+1, leaf j is node P + j.
        self._leaves = 1 << max(0, (self._capacity - 1).bit_length())
        self._tree = np.zeros(2 * self._leaves if self.prioritized else 0, np.float64)

    # ----------------------------------------------------------------- sizes
    def __len__(self) -> int:
        return self._size

    @property
    def capacity(self) -> int:
        return self._capacity

    @property
    def alpha(self) -> float:
        return self._alpha

    @property
    def nbytes(self) -> int:
        """Bytes of the preallocated arrays (data fields plus the sum-tree when prioritised)."""
        return sum(a.nbytes for a in self._data.values()) + self._tree.nbytes

    @staticmethod
    def bytes_per_transition(
        n_agents: int, obs_dim: int, state_dim: int, action_dim: int = 3, teacher: bool = False
    ) -> int:
        """Data bytes of one transition: ``4 (2 A O + 2 A act + A + 2 S) + 2 A``, and
        ``4 A act`` more with the teacher's actions.

        The prioritised sum-tree adds ``16 P / capacity`` bytes (P = capacity rounded up to a
        power of two), i.e. 16 to 32 bytes per transition.
        """
        specs = field_specs(n_agents, obs_dim, state_dim, action_dim, teacher)
        return sum(int(np.prod(s)) * d.itemsize for s, d in specs.values())

    # ----------------------------------------------------------------- insert
    def add(self, batch: Mapping[str, np.ndarray]) -> None:
        """Insert a chunk of N transitions (every field with leading axis N), oldest first.

        Past capacity the oldest items are overwritten; a chunk longer than the capacity
        keeps only its last ``capacity`` transitions. New items get the maximum priority.
        """
        n = self._validate(batch)
        if n == 0:
            return
        skip = max(0, n - self._capacity)
        start = (self._pos + skip) % self._capacity
        slots = self._write(batch, skip, start)
        self._pos = (self._pos + n) % self._capacity
        self._size = min(self._size + n, self._capacity)
        if self.prioritized:
            self._set_leaves(slots, np.full(len(slots), self._max_priority**self._alpha))

    def _validate(self, batch: Mapping[str, np.ndarray]) -> int:
        if not isinstance(batch, Mapping):
            raise TypeError(f"batch must be a mapping of field -> array, got {type(batch)}")
        fields = list(self._specs)
        missing, unknown = set(fields) - set(batch), set(batch) - set(fields)
        if missing or unknown:
            raise ValueError(
                f"batch fields: missing {sorted(missing)}, unknown {sorted(unknown)}; "
                f"expected exactly {fields}"
            )
        n = np.shape(batch["obs"])[0] if np.ndim(batch["obs"]) else -1
        for name, (shape, dtype) in self._specs.items():
            arr = np.asarray(batch[name])
            if arr.shape != (n, *shape):
                want = (n if n >= 0 else "N", *shape)
                raise ValueError(f"field {name!r}: shape {arr.shape}, expected {want}")
            if arr.dtype.kind != ("b" if dtype == np.bool_ else "f"):
                kind = "bool" if dtype == np.bool_ else "a float dtype (stored as float32)"
                raise ValueError(f"field {name!r}: dtype {arr.dtype}, expected {kind}")
        return int(n)

    def _write(self, batch: Mapping[str, np.ndarray], skip: int, start: int) -> np.ndarray:
        """Copy ``batch[skip:]`` into slots ``start, start+1, ..`` (wrapping); return the slots."""
        n = len(np.asarray(batch["obs"])) - skip
        first = min(n, self._capacity - start)
        for name, store in self._data.items():
            src = np.asarray(batch[name])[skip:]
            store[start : start + first] = src[:first]
            store[: n - first] = src[first:]
        return (start + np.arange(n)) % self._capacity

    # ----------------------------------------------------------------- read
    def get(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """Copies of the fields at buffer slots ``indices``."""
        idx = np.asarray(indices, dtype=np.int64)
        return {name: store[idx] for name, store in self._data.items()}

    def ordered_indices(self) -> np.ndarray:
        """Slots of the stored transitions, oldest first."""
        return (self._pos - self._size + np.arange(self._size)) % self._capacity

    def sample(
        self, batch_size: int, rng: np.random.Generator | None = None, beta: float | None = None
    ) -> dict[str, np.ndarray]:
        """A batch of ``batch_size`` transitions drawn with replacement.

        Besides the fields it holds ``indices`` (int64 buffer slots, for ``update_priorities``)
        and ``weights`` (float32 importance weights ``(len * P(j))^-beta`` divided by the
        batch maximum; all ones when uniform). ``rng`` defaults to the buffer's own generator
        and ``beta`` to the ``beta`` attribute.
        """
        batch_size = _check_int("batch_size", batch_size, 1)
        if self._size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer")
        rng = self._rng if rng is None else rng
        if self.prioritized:
            b = self.beta if beta is None else _check_float("beta", beta, 0.0, 1.0)
            idx, weights = self._sample_prioritized(batch_size, rng, b)
        else:
            idx = rng.integers(0, self._size, size=batch_size, dtype=np.int64)
            weights = np.ones(batch_size, np.float32)
        out = self.get(idx)
        out["indices"], out["weights"] = idx, weights
        return out

    # ----------------------------------------------------------------- priorities
    def _sample_prioritized(
        self, batch_size: int, rng: np.random.Generator, beta: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Stratified proportional draw: one uniform point in each of ``batch_size`` segments."""
        total = self._tree[1]
        u = (np.arange(batch_size) + rng.random(batch_size)) * (total / batch_size)
        node = np.ones(batch_size, np.int64)
        while node[0] < self._leaves:  # one iteration per tree level
            left = self._tree[2 * node]
            right = u >= left
            u = np.where(right, u - left, u)
            node = 2 * node + right
        idx = np.minimum(node - self._leaves, self._size - 1)  # guards float round-off at the edge
        prob = self._tree[self._leaves + idx] / total
        weights = (self._size * prob) ** -beta
        return idx, (weights / weights.max()).astype(np.float32)

    def update_priorities(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """Set the priorities (e.g. ``|td| + eps``, > 0) of ``indices``; stored as ``p**alpha``.

        Where an index repeats, the last priority given wins.
        """
        if not self.prioritized:
            raise ValueError("update_priorities needs a buffer built with prioritized=True")
        idx = np.asarray(indices, dtype=np.int64).ravel()
        p = np.asarray(priorities, dtype=np.float64).ravel()
        if idx.shape != p.shape:
            raise ValueError(f"indices {idx.shape} and priorities {p.shape} differ in length")
        if idx.size and (idx.min() < 0 or idx.max() >= self._size):
            raise ValueError(f"indices must lie in [0, {self._size}), got {idx.min()}..{idx.max()}")
        if not np.all(np.isfinite(p) & (p > 0)):
            raise ValueError("priorities must be finite and > 0 (add an eps to |td|)")
        if idx.size:
            self._max_priority = max(self._max_priority, float(p.max()))
            self._set_leaves(idx, p**self._alpha)

    def priorities(self) -> np.ndarray:
        """Stored priorities ``p**alpha`` of slots ``0 .. len-1`` (a copy)."""
        return self._tree[self._leaves : self._leaves + self._size].copy()

    def _set_leaves(self, slots: np.ndarray, values: np.ndarray) -> None:
        """Write leaf values and recompute their ancestors, one vectorised pass per level."""
        node = self._leaves + slots
        self._tree[node] = values
        node = np.unique(node[node > 1] // 2)
        while node.size:
            self._tree[node] = self._tree[2 * node] + self._tree[2 * node + 1]
            node = np.unique(node[node > 1] // 2)

    # ----------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, np.ndarray]:
        """Contents and position as numpy arrays (``np.savez(path, **buf.state_dict())``).

        Only the filled slots ``0 .. len-1`` are saved. The generator state is a JSON string.
        """
        d: dict[str, np.ndarray] = {k: v[: self._size].copy() for k, v in self._data.items()}
        for name in ("capacity", *_DIMS):
            d[name] = np.array(getattr(self, name), np.int64)
        d["position"], d["size"] = np.array(self._pos, np.int64), np.array(self._size, np.int64)
        d["prioritized"] = np.array(self.prioritized)
        d["alpha"], d["beta"] = np.array(self._alpha), np.array(self.beta)
        d["max_priority"] = np.array(self._max_priority)
        d["priorities"] = self.priorities() if self.prioritized else np.zeros(0)
        d["rng_state"] = np.array(json.dumps(self._rng.bit_generator.state))
        return d

    def load_state_dict(self, d: Mapping[str, np.ndarray]) -> None:
        """Restore a ``state_dict`` (or an ``np.load`` of one); checked before anything changes."""
        size, pos, arrays = self._checked_state(d)
        for name, store in self._data.items():
            store[:size] = arrays[name]
            store[size : self._size] = 0  # only slots that held data: keeps pages uncommitted
        self._size, self._pos = size, pos
        self.beta = float(np.asarray(d["beta"]))
        self._max_priority = float(np.asarray(d["max_priority"]))
        if self.prioritized:
            self._tree[:] = 0
            self._set_leaves(np.arange(size), arrays["priorities"])
        self._rng.bit_generator.state = json.loads(str(np.asarray(d["rng_state"])))

    def _checked_state(self, d: Mapping[str, np.ndarray]) -> tuple[int, int, dict]:
        for name in ("capacity", *_DIMS, "prioritized", "alpha"):
            theirs, ours = np.asarray(d[name]).item(), getattr(self, name)
            if theirs != ours:
                raise ValueError(f"state_dict {name}={theirs} does not match this buffer's {ours}")
        if ("teacher" in d) != self.teacher:
            held = "holds" if "teacher" in d else "has no"
            raise ValueError(
                f"state_dict {held} teacher actions; this buffer was built with "
                f"teacher={self.teacher} (the run's learners and the saved run's differ)"
            )
        size, pos = int(np.asarray(d["size"])), int(np.asarray(d["position"]))
        if not (0 <= size <= self._capacity and 0 <= pos < self._capacity):
            raise ValueError(f"state_dict size={size} / position={pos} out of range")
        arrays = {name: np.asarray(d[name]) for name in self._data}
        arrays["priorities"] = np.asarray(d["priorities"], np.float64)
        for name, arr in arrays.items():
            want = (size,) if name == "priorities" else (size, *self._data[name].shape[1:])
            if (name != "priorities" or self.prioritized) and arr.shape != want:
                raise ValueError(f"state_dict {name!r}: shape {arr.shape}, expected {want}")
        return size, pos, arrays
