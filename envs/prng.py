"""Counter-based random numbers: each battle's draws depend only on its own key and step.

A battle carries a 64-bit key; the uniforms it uses at step ``t`` for purpose ``stream`` are a
hash of ``(key, t, stream, index)`` (SplitMix64's finaliser).  So a battle's trajectory does not
depend on which other battles share its batch, a battle reset in place does not shift anyone
else's random stream, and the single-battle adapter reproduces the batched core exactly.
"""

from __future__ import annotations

import functools

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_S8, _S16 = np.uint64(8), np.uint64(16)

# Streams: one constant per purpose, so no two purposes ever share draws.
SPAWN = 1
JAM_NOISE = 2
HIT_ROLL = 3
NEXT_KEY = 4


def mix(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser, elementwise on uint64 (wrapping arithmetic is intended)."""
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    return x ^ (x >> _S31)


def stream_keys(key_B: np.ndarray, t_B: np.ndarray, stream: int) -> np.ndarray:
    """One uint64 key per battle for (step, purpose)."""
    return mix(key_B + _position(t_B, stream) * _GOLDEN)


def _position(t_B: np.ndarray, stream: int) -> np.ndarray:
    # (t, stream, index) packed into one counter: 16 bits of index, 8 of stream, t above.
    return ((t_B.astype(np.uint64) << _S8) + np.uint64(stream)) << _S16


def uniform(key_B: np.ndarray, t_B: np.ndarray, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Uniforms in [0, 1) of shape ``(B, *shape)``; battle b's block depends on key_B[b] only.

    SplitMix64 read at a position: the state ``key + position * golden`` is distinct for every
    (t, stream, index) of a battle, and one finaliser pass turns it into 64 random bits.
    """
    n = int(np.prod(shape)) if shape else 1
    if n > 1 << 16:
        raise ValueError(f"at most {1 << 16} draws per battle, step and stream, got {n}")
    pos = _position(t_B, stream)[:, None] + _indices(n)
    bits = mix(key_B[:, None] + pos * _GOLDEN)
    return ((bits >> _S11) * _TO_UNIT).reshape((len(key_B), *shape))


_TO_UNIT = 1.0 / 9007199254740992.0  # 2**-53: the top 53 bits become a double in [0, 1)


@functools.lru_cache(maxsize=32)
def _indices(n: int) -> np.ndarray:
    out = np.arange(n, dtype=np.uint64)[None, :]
    out.setflags(write=False)
    return out


def next_keys(key_B: np.ndarray, episode_B: np.ndarray) -> np.ndarray:
    """Key of a battle slot's next episode, derived from its current key."""
    return stream_keys(key_B, episode_B, NEXT_KEY)


def keys_from_seed(seed: int, n: int) -> np.ndarray:
    """Deterministic battle keys for a user seed (the adapter's ``reset(seed=...)``)."""
    base = mix(np.array([seed & 0xFFFFFFFFFFFFFFFF], dtype=np.uint64) + _GOLDEN)
    return mix(base + np.arange(n, dtype=np.uint64) * _GOLDEN)
