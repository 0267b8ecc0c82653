"""Plug-ins by name, imported on first use: names and descriptions without numba.

A :class:`Registry` maps a name to a plug-in record (:mod:`pmsm.plugins.contracts`) and holds, for each, a one-line
description and where the record lives (``"module:attribute"``, or a function that builds it). Listing
names and descriptions imports nothing, so ``pmsm scenarios``, ``--help`` and every name check start in a
fraction of a second; looking a plug-in up imports its module (and numba) once. The registries:

- :data:`pmsm.estimators.ESTIMATORS` and :data:`pmsm.controllers.CONTROLLERS`, declared in those packages'
  ``__init__``;
- :data:`PLANTS`, declared here (``pmsm.truth.plants`` re-exports it);
- :data:`STAGES`, the truth's non-idealities between the drive and the motor and at the sensor
  (:class:`pmsm.plugins.contracts.Stage`), declared here: a loop composes those its scenario's truth has, in this order.

A test loads every entry and checks that the record's name and description are the ones registered here,
and that no plug-in record of the package is left unregistered.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable, Iterator, Mapping
from typing import Generic, TypeVar

__all__ = ["PLANTS", "STAGES", "Registry", "close_names", "unknown_name"]

T = TypeVar("T")


def close_names(name: str, choices: list[str] | tuple[str, ...], n: int = 2) -> list[str]:
    """The names in ``choices`` close to ``name`` (typos: a dropped, doubled or swapped character).

    Parameters
    ----------
    name : str
        The name given.
    choices : list or tuple of str
        The known names.
    n : int
        At most this many.

    Returns
    -------
    list of str
        The close names, closest first; empty where none is close.
    """
    return difflib.get_close_matches(name, list(choices), n=n, cutoff=0.75)


def unknown_name(what: str, name: str, choices: list[str] | tuple[str, ...]) -> str:
    """The one-line message for an unknown name, with close names first when there are any.

    Parameters
    ----------
    what : str
        What kind of name it is (``estimator``, ``scenario``).
    name : str
        The name given.
    choices : list or tuple of str
        The known names, listed in the message.

    Returns
    -------
    str
        The message.
    """
    near = close_names(name, choices)
    hint = f"did you mean {' or '.join(repr(c) for c in near)}? " if near else ""
    return f"unknown {what} {name!r}; {hint}choose from {', '.join(choices)}"


class Registry(Mapping[str, T], Generic[T]):
    """Name -> plug-in record, each imported on first access (see the module docstring).

    Parameters
    ----------
    what : str
        What the records are (``estimator``), for the messages.
    entries : dict
        ``name -> (description, target)``: the target is ``"module:attribute"`` or a function that builds
        the record.
    """

    def __init__(self, what: str, entries: dict[str, tuple[str, str | Callable[[], T]]]) -> None:
        self.what = what
        self._entries = dict(entries)
        self._loaded: dict[str, T] = {}

    def description(self, name: str) -> str:
        """The one-line description of ``name``, importing nothing.

        Parameters
        ----------
        name : str
            A registered name (``KeyError`` otherwise).

        Returns
        -------
        str
            The description.
        """
        return self._entries[name][0]

    def descriptions(self) -> dict[str, str]:
        """Every name with its description, importing nothing.

        Returns
        -------
        dict of str to str
            ``name -> description``, in registration order.
        """
        return {name: desc for name, (desc, _) in self._entries.items()}

    def __getitem__(self, name: str) -> T:
        if name not in self._loaded:
            if name not in self._entries:
                raise KeyError(name)
            target = self._entries[name][1]
            if callable(target):
                self._loaded[name] = target()
            else:
                module, attr = target.split(":")
                self._loaded[name] = getattr(importlib.import_module(module), attr)
        return self._loaded[name]

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def register(self, name: str, description: str, target: str | Callable[[], T]) -> None:
        """Add a plug-in from outside the package (a user's module, a test): it then runs by name in every
        command and study, like the built-in ones.

        Parameters
        ----------
        name : str
            Its name; ``ValueError`` where one is registered already.
        description : str
            One line, as ``pmsm scenarios`` lists it.
        target : str or callable
            ``"module:attribute"`` of the record, or a function that builds it.
        """
        if name in self._entries:
            raise ValueError(f"{self.what} {name!r} is registered already; choose another name")
        self._entries[name] = (description, target)

    def unregister(self, name: str) -> None:
        """Remove a plug-in added with :meth:`register`.

        Parameters
        ----------
        name : str
            Its name.
        """
        self._entries.pop(name)
        self._loaded.pop(name, None)

    def pick(self, name: str) -> T:
        """The plug-in called ``name``; ``ValueError`` naming close names and the choices otherwise.

        Parameters
        ----------
        name : str
            The name a user gave.

        Returns
        -------
        object
            The plug-in record, its module imported on first use.
        """
        if name not in self._entries:
            raise ValueError(unknown_name(self.what, name, tuple(self._entries)))
        return self[name]

    def __repr__(self) -> str:
        return f"Registry({self.what!r}, {list(self._entries)})"


PLANTS: Registry = Registry(
    "plant",
    {
        "euler-ab": ("the seed's Euler alpha-beta model (3) with N(0, Q) process noise", "pmsm.truth.plants:EULER_AB"),
        "salient-dq": (
            "salient d-q model (Ld, Lq) with N(0, Q) process noise",
            "pmsm.truth.plants:SALIENT_DQ",
        ),
        "continuous": (
            "the continuous model (1), RK4 with n_sub substeps per sample (voltage and load held), "
            "N(0, Q) process noise",
            "pmsm.truth.plants:CONTINUOUS",
        ),
    },
)


STAGES: Registry = Registry(
    "truth stage",
    {
        "computation-delay": (
            "one-sample computation delay of the voltage (truth.delay_samples)",
            "pmsm.truth.inverter:DELAY",
        ),
        "dead-time": (
            "the inverter's dead-time voltage error -U_dt sign(i) per phase (truth.inverter)",
            "pmsm.truth.inverter:DEAD_TIME",
        ),
        "sensor-gain-offset": (
            "current sensor gain and offset per axis (truth.sensor)",
            "pmsm.truth.sensor:GAIN_OFFSET",
        ),
        "sensor-noise": ("model (4)'s current-sensor noise N(0, R)", "pmsm.truth.sensor:NOISE"),
        "sensor-quantization": (
            "the ADC's rounding to truth.sensor.quantization [A]",
            "pmsm.truth.sensor:QUANTIZATION",
        ),
    },
)
