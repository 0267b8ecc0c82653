"""The checks of a user's scalar inputs, each defined once: counts, indices and seeds, finite numbers.

Every entry point (the library's functions, the study files, the environments, the command line) checks a
count, a seed or a weight with these, so one input gets one rule and one message wherever it is given: a
``ValueError`` of one line that names the input (as the caller calls it: ``runs``, ``--runs``, ``runs`` of a
study file), says what it must be and what it got. The command line turns the error into its one-line message
and exit code 2 (:mod:`pmsm.cli.options`). A bool is refused where a count or a number is meant: ``True`` is an
``int`` to Python but never what a user means by a number of runs.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["INDEX_LIMIT", "check_count", "check_index", "check_number", "check_seed"]

#: Seeds and run indices are below 2^63 (they feed the counter-based random streams as unsigned 64-bit words).
INDEX_LIMIT = 2**63


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def check_count(value: object, name: str, lo: int = 1, hi: int | None = None) -> int:
    """``value`` as an int if it is an integer in ``[lo, hi]`` (``hi`` None: no upper end), else a ``ValueError``.

    Parameters
    ----------
    value : object
        The input (a number of runs, threads, a block size).
    name : str
        Its name in the message.
    lo : int
        The least value allowed.
    hi : int or None
        The largest value allowed (None: any).

    Returns
    -------
    int
        ``value`` as a Python int.

    Raises
    ------
    ValueError
        ``"runs must be a positive integer, got 0"``, or ``"... must be an integer in [lo, hi], got ..."``.
    """
    if _is_int(value) and value >= lo and (hi is None or value <= hi):
        return int(value)
    if hi is not None:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    what = "a positive integer" if lo == 1 else f"an integer >= {lo}"
    raise ValueError(f"{name} must be {what}, got {value!r}")


def check_index(value: object, name: str) -> int:
    """``value`` as an int if it is an integer in ``[0, 2^63)`` (a seed, a run index), else a ``ValueError``.

    Parameters
    ----------
    value : object
        The input.
    name : str
        Its name in the message.

    Returns
    -------
    int
        ``value`` as a Python int.
    """
    if _is_int(value) and 0 <= value < INDEX_LIMIT:
        return int(value)
    raise ValueError(f"{name} must be an integer in [0, 2^63), got {value!r}")


def check_seed(seed: object, name: str = "seed") -> int:
    """:func:`check_index` for a study's seed.

    Parameters
    ----------
    seed : object
        The input.
    name : str
        Its name in the message.

    Returns
    -------
    int
        ``seed`` as a Python int.
    """
    return check_index(seed, name)


def check_number(value: object, name: str, minimum: float = 0.0, strict: bool = False) -> float:
    """``value`` as a float if it is a finite number ``>= minimum`` (``> minimum`` where ``strict``).

    Parameters
    ----------
    value : object
        The input (a loss weight, a horizon).
    name : str
        Its name in the message.
    minimum : float
        The bound.
    strict : bool
        Whether ``minimum`` itself is refused.

    Returns
    -------
    float
        ``value`` as a Python float.

    Raises
    ------
    ValueError
        ``"q must be a finite number >= 0, got -1.0"``.
    """
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    if ok and math.isfinite(value) and (value > minimum if strict else value >= minimum):
        return float(value)
    raise ValueError(f"{name} must be a finite number {'>' if strict else '>='} {minimum:g}, got {value!r}")
