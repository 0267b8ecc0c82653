"""Counter-based random streams for reproducible, batch-independent Monte Carlo.

Each Monte Carlo run ``i`` of a study with seed ``s`` owns its streams: the stream key is a hash of
``(s, i, stream)``, so run ``i`` sees the same noise whatever the batch size, chunking, thread count or
the controller being compared (common random numbers). The generator is SplitMix64 (Steele, Lea &
Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014), whose output function passes
BigCrush; normals use Marsaglia's polar method. A stream is a 1-slot ``uint64`` array holding the
generator state, kept by the caller, so the kernels stay pure functions of explicit state.

Streams: ``PLANT`` (initial state, process and sensor noise) and ``ESTIMATOR`` (particle filters etc.).
"""

from __future__ import annotations

import math

import numpy as np

from pmsm.numerics.jit import inline_kernel, kernel

__all__ = ["ESTIMATOR", "PLANT", "new_stream", "normal", "normals", "stream_key", "uniform"]

PLANT = 0
ESTIMATOR = 1

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO_M53 = 1.0 / 9007199254740992.0


@inline_kernel
def _mix64(z: np.uint64) -> np.uint64:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@kernel
def stream_key(seed: int, run: int, stream: int) -> np.uint64:
    """The starting state of stream ``stream`` of run ``run`` under ``seed``.

    Parameters
    ----------
    seed : int
        The study's seed.
    run : int
        The Monte Carlo run's index.
    stream : int
        Which stream of the run (:data:`PLANT`, :data:`ESTIMATOR`).

    Returns
    -------
    numpy.uint64
        The SplitMix64 state the stream starts from.
    """
    k = _mix64(np.uint64(seed) + _GAMMA)
    k = _mix64(k ^ (np.uint64(run) * _M1 + _GAMMA))
    return _mix64(k ^ (np.uint64(stream) * _M2 + _GAMMA))


@kernel
def new_stream(seed: int, run: int, stream: int) -> np.ndarray:
    """A fresh stream state for run ``run``.

    Parameters
    ----------
    seed : int
        The study's seed.
    run : int
        The Monte Carlo run's index.
    stream : int
        Which stream of the run (:data:`PLANT`, :data:`ESTIMATOR`).

    Returns
    -------
    ndarray
        The stream, a 1-slot ``uint64`` array for :func:`uniform`, :func:`normal` and :func:`normals`.
    """
    st = np.empty(1, dtype=np.uint64)
    st[0] = stream_key(seed, run, stream)
    return st


@inline_kernel
def uniform(st: np.ndarray) -> float:
    """A uniform draw on [0, 1) with 53 random bits.

    Parameters
    ----------
    st : ndarray
        The stream: a 1-slot ``uint64`` array holding the generator state, advanced in place.

    Returns
    -------
    float
        The draw.
    """
    st[0] = st[0] + _GAMMA
    return float(_mix64(st[0]) >> _S11) * _TWO_M53


@inline_kernel
def _polar_pair(st: np.ndarray) -> tuple[float, float]:
    while True:
        v1 = 2.0 * uniform(st) - 1.0
        v2 = 2.0 * uniform(st) - 1.0
        s = v1 * v1 + v2 * v2
        if 0.0 < s < 1.0:
            f = math.sqrt(-2.0 * math.log(s) / s)
            return v1 * f, v2 * f


@kernel
def normals(st: np.ndarray, out: np.ndarray) -> None:
    """Fill ``out`` (1-D) with independent standard normals, drawn in pairs.

    Parameters
    ----------
    st : ndarray
        The stream: a 1-slot ``uint64`` array holding the generator state, advanced in place.
    out : ndarray
        Filled in place, shape (n,).
    """
    n = out.shape[0]
    k = 0
    while k + 1 < n:
        z1, z2 = _polar_pair(st)
        out[k] = z1
        out[k + 1] = z2
        k += 2
    if k < n:
        z1, _ = _polar_pair(st)
        out[k] = z1


@kernel
def normal(st: np.ndarray) -> float:
    """One standard normal (the pair's second value is discarded).

    Parameters
    ----------
    st : ndarray
        The stream: a 1-slot ``uint64`` array holding the generator state, advanced in place.

    Returns
    -------
    float
        The draw.
    """
    z1, _ = _polar_pair(st)
    return z1
