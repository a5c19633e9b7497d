"""Random draws that depend only on the seed, the run's index and the parameter's name.

A counter-based generator: the draw of run ``i`` for parameter ``name`` is a hash
(splitmix64, twice) of ``(seed, name, i)`` turned into a uniform in (0, 1), so any chunk
computes exactly the draws of its own runs, whatever the chunking, the scheduler or the
order the chunks run in, and adding a varied parameter leaves the others' draws as they
were.  Normal draws go through the inverse normal CDF (``scipy.special.ndtri``).
"""

from __future__ import annotations

import hashlib

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(z: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on a uint64 array (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = z + _GOLDEN
        z = (z ^ (z >> np.uint64(30))) * _M1
        z = (z ^ (z >> np.uint64(27))) * _M2
        return z ^ (z >> np.uint64(31))


def stream_key(seed: int, name: str) -> np.uint64:
    """The 64-bit key of one parameter's stream of draws."""
    h = int.from_bytes(hashlib.sha256(f"{int(seed)}:{name}".encode()).digest()[:8], "little")
    return np.uint64(h)


def uniforms(seed: int, name: str, index: np.ndarray) -> np.ndarray:
    """Uniform draws in the open interval (0, 1), one per run index (shape of ``index``)."""
    i = np.asarray(index, dtype=np.uint64)
    with np.errstate(over="ignore"):
        h = _mix(_mix(i ^ stream_key(seed, name)) + _GOLDEN)
    return ((h >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 2.0 ** 53)


def normals(seed: int, name: str, index: np.ndarray) -> np.ndarray:
    """Standard normal draws, one per run index."""
    from scipy.special import ndtri
    return ndtri(uniforms(seed, name, index))
