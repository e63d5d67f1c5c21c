"""The joint-transition replay buffer (agents.replay): ring order, sampling, priorities, IO."""

from __future__ import annotations

import numpy as np
import pytest

from agents.replay import FIELDS, ReplayBuffer, field_specs

pytestmark = pytest.mark.in_process

A, OBS, S = 3, 4, 5


def chunk(ids: np.ndarray | range, a: int = A, o: int = OBS, s: int = S) -> dict[str, np.ndarray]:
    """Transitions whose every field encodes the transition id (exact in float32)."""
    i = np.asarray(ids, dtype=np.float32)
    n = len(i)

    def fill(shape: tuple[int, ...], value: np.ndarray) -> np.ndarray:
        return np.broadcast_to(value.reshape(n, *[1] * len(shape)), (n, *shape)).copy()

    return {
        "obs": fill((a, o), i),
        "actions": fill((a, 3), -i),
        "rewards": fill((a,), i + 0.5),
        "next_obs": fill((a, o), i + 1),
        "next_actions": fill((a, 3), -(i + 1)),
        "done": fill((a,), i % 3 == 0),
        "active": fill((a,), i % 2 == 0),
        "state": fill((s,), 2 * i),
        "next_state": fill((s,), 2 * i + 1),
    }


def ids_of(batch: dict[str, np.ndarray]) -> np.ndarray:
    """The id of each row, after checking that all its fields come from that one transition."""
    ids = batch["obs"][:, 0, 0]
    expected = chunk(ids)
    for name in FIELDS:
        np.testing.assert_array_equal(batch[name], expected[name], err_msg=name)
    return ids.astype(np.int64)


def filled(capacity: int, n: int, **kw: object) -> ReplayBuffer:
    buf = ReplayBuffer(capacity, A, OBS, S, **kw)
    buf.add(chunk(range(n)))
    return buf


def stored_ids(buf: ReplayBuffer) -> list[int]:
    return ids_of(buf.get(buf.ordered_indices())).tolist()


# ---------------------------------------------------------------- ring order


def test_wrap_around_keeps_the_newest_capacity_items_in_order() -> None:
    buf = ReplayBuffer(7, A, OBS, S)
    for start in range(0, 12, 3):
        buf.add(chunk(range(start, start + 3)))
    assert len(buf) == 7 and buf.capacity == 7
    assert stored_ids(buf) == list(range(5, 12))


def test_chunk_larger_than_capacity_keeps_its_last_items() -> None:
    buf = ReplayBuffer(5, A, OBS, S)
    buf.add(chunk(range(2)))
    buf.add(chunk(range(100, 113)))
    assert len(buf) == 5
    assert stored_ids(buf) == list(range(108, 113))
    buf.add(chunk(range(200, 202)))
    assert stored_ids(buf) == [110, 111, 112, 200, 201]


def test_empty_chunk_is_a_no_op() -> None:
    buf = filled(4, 2)
    buf.add(chunk(range(0)))
    assert len(buf) == 2 and stored_ids(buf) == [0, 1]


# ---------------------------------------------------------------- uniform sampling


def test_samples_are_inserted_transitions_with_all_fields_aligned() -> None:
    buf = ReplayBuffer(50, A, OBS, S, seed=0)
    buf.add(chunk(range(30)))
    buf.add(chunk(range(1000, 1040)))  # wraps: keeps 1000..1039 and 20..29
    batch = buf.sample(500)
    ids = ids_of(batch)
    assert set(ids) <= set(range(20, 30)) | set(range(1000, 1040))
    assert batch["indices"].dtype == np.int64 and np.all(batch["weights"] == 1)
    np.testing.assert_array_equal(ids_of(buf.get(batch["indices"])), ids)


def chi_square(counts: np.ndarray, probs: np.ndarray) -> float:
    expected = probs * counts.sum()
    return float(((counts - expected) ** 2 / expected).sum())


def test_uniform_sampling_frequencies_are_equal() -> None:
    buf = filled(20, 20)
    idx = buf.sample(200_000, rng=np.random.default_rng(1))["indices"]
    counts = np.bincount(idx, minlength=20)
    assert chi_square(counts, np.full(20, 1 / 20)) < 50  # 19 dof: mean 19, sd 6


# ---------------------------------------------------------------- prioritized sampling


def test_prioritized_frequencies_are_proportional_to_priorities() -> None:
    buf = filled(10, 10, prioritized=True, alpha=0.5, seed=2)  # 10 leaves in a 16-leaf tree
    p = np.arange(1, 11, dtype=np.float64)
    buf.update_priorities(np.arange(10), p**2)  # stored p**2 ** 0.5 = p
    np.testing.assert_allclose(buf.priorities(), p)
    counts = np.zeros(10)
    for _ in range(50):
        counts += np.bincount(buf.sample(4000)["indices"], minlength=10)
    assert chi_square(counts, p / p.sum()) < 35  # 9 dof: mean 9, sd 4.2


def test_importance_weights_hand_computed() -> None:
    buf = filled(4, 4, prioritized=True, alpha=1.0, beta=0.5, seed=3)
    buf.update_priorities([0, 1, 2, 3], [1.0, 2.0, 3.0, 4.0])
    # P(j) = p_j / 10; w_j = (N P(j))^-beta = (0.4, 0.8, 1.2, 1.6)^-0.5, then / batch max.
    w = np.array([0.4, 0.8, 1.2, 1.6]) ** -0.5
    batch = buf.sample(64)
    idx = batch["indices"]
    assert set(idx) == {0, 1, 2, 3}
    np.testing.assert_allclose(batch["weights"], w[idx] / w[idx].max(), rtol=1e-6)
    np.testing.assert_allclose(batch["weights"][idx == 0], 1.0)
    # beta given to sample overrides the attribute; beta = 0 means no correction.
    assert np.all(buf.sample(16, beta=0.0)["weights"] == 1)


def test_update_priorities_changes_the_distribution_and_new_items_get_the_max() -> None:
    buf = filled(8, 8, prioritized=True, alpha=1.0, seed=4)
    before = np.bincount(buf.sample(8000)["indices"], minlength=8)
    assert before.min() > 800  # all start at the max priority 1: uniform
    buf.update_priorities(np.arange(8), [0.01] * 7 + [50.0])
    after = np.bincount(buf.sample(8000)["indices"], minlength=8)
    assert after[7] / 8000 == pytest.approx(50 / 50.07, abs=0.01)
    buf.add(chunk([99]))  # overwrites slot 0 with the max priority seen so far
    assert buf.priorities()[0] == 50.0


def test_update_priorities_is_validated() -> None:
    buf = filled(8, 5, prioritized=True)
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        buf.update_priorities([5], [1.0])
    with pytest.raises(ValueError, match="> 0"):
        buf.update_priorities([0], [0.0])
    with pytest.raises(ValueError, match="length"):
        buf.update_priorities([0, 1], [1.0])
    with pytest.raises(ValueError, match="prioritized=True"):
        filled(8, 5).update_priorities([0], [1.0])


def test_capacity_one_and_sampling_from_empty() -> None:
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(3, A, OBS, S).sample(1)
    buf = filled(1, 3, prioritized=True)
    assert ids_of(buf.sample(5)).tolist() == [2] * 5


# ---------------------------------------------------------------- checkpoints


@pytest.mark.parametrize("prioritized", [False, True])
def test_state_dict_round_trip_gives_identical_samples(tmp_path, prioritized: bool) -> None:
    buf = ReplayBuffer(16, A, OBS, S, prioritized=prioritized, seed=5)
    buf.add(chunk(range(25)))
    if prioritized:
        buf.update_priorities(np.arange(16), np.linspace(0.1, 3.0, 16))
    np.savez(tmp_path / "buf.npz", **buf.state_dict())
    other = ReplayBuffer(16, A, OBS, S, prioritized=prioritized, seed=123)
    with np.load(tmp_path / "buf.npz") as saved:
        other.load_state_dict(saved)
    assert len(other) == 16 and stored_ids(other) == stored_ids(buf)
    for b1, b2 in [(buf.sample(32), other.sample(32))] + [  # own rng state restored
        (
            buf.sample(32, rng=np.random.default_rng(7)),
            other.sample(32, rng=np.random.default_rng(7)),
        )
    ]:
        for name in b1:
            np.testing.assert_array_equal(b1[name], b2[name], err_msg=name)
    buf.add(chunk([500]))
    other.add(chunk([500]))  # the position was restored too
    assert stored_ids(other) == stored_ids(buf)


def test_loading_into_another_shape_names_the_mismatch() -> None:
    state = filled(8, 3).state_dict()
    with pytest.raises(ValueError, match="obs_dim"):
        ReplayBuffer(8, A, OBS + 1, S).load_state_dict(state)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(9, A, OBS, S).load_state_dict(state)
    with pytest.raises(ValueError, match="prioritized"):
        ReplayBuffer(8, A, OBS, S, prioritized=True).load_state_dict(state)


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda b: b.pop("next_actions"), "missing.*next_actions"),
        (lambda b: b.update(extra=b["rewards"]), "unknown.*extra"),
        (lambda b: b.update(obs=b["obs"][:, :, :-1]), r"'obs'.*\(6, 3, 4\)"),
        (lambda b: b.update(state=b["state"][:-1]), r"'state'.*\(6, 5\)"),
        (lambda b: b.update(done=b["done"].astype(np.int8)), "'done'.*bool"),
        (lambda b: b.update(actions=b["actions"].astype(np.int32)), "'actions'.*float"),
    ],
)
def test_bad_chunks_are_refused_with_the_field_named(edit, match: str) -> None:
    buf = ReplayBuffer(10, A, OBS, S)
    batch = chunk(range(6))
    edit(batch)
    with pytest.raises(ValueError, match=match):
        buf.add(batch)
    assert len(buf) == 0


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"capacity": 0}, "capacity"),
        ({"n_agents": True}, "n_agents"),
        ({"obs_dim": 2.5}, "obs_dim"),
        ({"action_dim": 0}, "action_dim"),
        ({"alpha": 1.5}, "alpha"),
        ({"beta": -0.1}, "beta"),
    ],
)
def test_bad_arguments_are_refused_with_the_range(kw: dict, name: str) -> None:
    args = {"capacity": 4, "n_agents": A, "obs_dim": OBS, "state_dim": S} | kw
    with pytest.raises(ValueError, match=rf"{name} must be .*(>=|\[)"):
        ReplayBuffer(**args)


# ---------------------------------------------------------------- memory


def test_nbytes_is_the_sum_of_the_arrays() -> None:
    bpt = ReplayBuffer.bytes_per_transition(A, OBS, S)
    assert bpt == 4 * (2 * A * OBS + 2 * A * 3 + A + 2 * S) + 2 * A
    specs = field_specs(A, OBS, S)
    expected = sum(1000 * np.zeros(s, d).nbytes for s, d in specs.values())
    uniform = ReplayBuffer(1000, A, OBS, S)
    assert uniform.nbytes == expected == 1000 * bpt
    assert ReplayBuffer(1000, A, OBS, S, prioritized=True).nbytes == expected + 2 * 1024 * 8
    assert ReplayBuffer.bytes_per_transition(10, 83, 101) == 7748  # default 5v5


# ---------------------------------------------------------------- teacher actions


def test_a_teacher_buffer_keeps_the_teachers_actions_aligned_and_requires_them(tmp_path) -> None:
    buf = ReplayBuffer(8, A, OBS, S, teacher=True, seed=1)
    plain = chunk(range(5))
    with pytest.raises(ValueError, match="missing.*teacher"):
        buf.add(plain)
    with pytest.raises(ValueError, match="unknown.*teacher"):
        ReplayBuffer(8, A, OBS, S).add({**plain, "teacher": plain["actions"]})
    taught = {**plain, "teacher": plain["actions"] * 10}  # -10 * id, to check alignment
    buf.add(taught)
    got = buf.sample(16)
    np.testing.assert_array_equal(got["teacher"], -10 * got["obs"][:, :, :3])
    assert ReplayBuffer.bytes_per_transition(A, OBS, S, teacher=True) == (
        ReplayBuffer.bytes_per_transition(A, OBS, S) + 4 * A * 3
    )
    # Checkpoints keep them, and a buffer of the other kind refuses to load them.
    np.savez(tmp_path / "buf.npz", **buf.state_dict())
    other = ReplayBuffer(8, A, OBS, S, teacher=True)
    with np.load(tmp_path / "buf.npz") as saved:
        other.load_state_dict(saved)
        with pytest.raises(ValueError, match="holds teacher actions.*teacher=False"):
            ReplayBuffer(8, A, OBS, S).load_state_dict(saved)
    np.testing.assert_array_equal(other.get(np.arange(5))["teacher"], taught["teacher"])
    with pytest.raises(ValueError, match="has no teacher actions.*teacher=True"):
        ReplayBuffer(8, A, OBS, S, teacher=True).load_state_dict(filled(8, 3).state_dict())
