"""The plug-in registries: names and descriptions without numba, one place to register, nothing left out."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys

import pytest

import pmsm
from pmsm.controllers import CONTROLLERS
from pmsm.estimators import ESTIMATORS
from pmsm.plugins.contracts import Controller, Estimator, Plant, Stage
from pmsm.plugins.registry import PLANTS, STAGES, Registry, close_names, unknown_name

REGISTRIES = {
    "estimator": (ESTIMATORS, Estimator),
    "controller": (CONTROLLERS, Controller),
    "plant": (PLANTS, Plant),
    "stage": (STAGES, Stage),
}


@pytest.mark.parametrize("what", list(REGISTRIES))
def test_every_entry_loads_the_record_it_describes(what):
    reg, cls = REGISTRIES[what]
    for name in reg:
        record = reg[name]
        assert isinstance(record, cls)
        assert record.name == name
        assert record.description == reg.description(name), name  # the registered text is the record's
        assert reg[name] is record  # loaded once


def test_no_plugin_record_of_the_package_is_left_unregistered():
    registered = {id(reg[n]) for reg, _ in REGISTRIES.values() for n in reg}
    found = []
    for mod in pkgutil.walk_packages(pmsm.__path__, "pmsm."):
        if mod.name in ("pmsm.__main__",):
            continue
        m = importlib.import_module(mod.name)
        for attr, value in vars(m).items():
            if isinstance(value, Estimator | Controller | Plant | Stage):
                found.append((mod.name, attr, value))
    assert found
    missing = [f"{m}.{a}" for m, a, v in found if id(v) not in registered]
    assert not missing, f"plug-ins not in a registry: {missing}"


def test_listing_names_imports_no_numba():
    check = "\n".join([
        "import sys, pmsm.cli as c",
        "try:",
        "    c.main(['scenarios'])",
        "except SystemExit:",
        "    pass",
        "print('numba' in sys.modules, 'pmsm.plugins.contracts' in sys.modules)",
    ])  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=60)
    lines = proc.stdout.strip().splitlines()
    assert "  dual-h34 " in proc.stdout and lines[-1] == "False False", proc.stderr


def test_pick_suggests_close_names_only():
    reg = Registry("thing", {"alpha": ("a", lambda: 1), "beta": ("b", lambda: 2)})
    assert reg.pick("beta") == 2
    with pytest.raises(ValueError, match=r"^unknown thing 'alpah'; did you mean 'alpha'\? choose from alpha, beta$"):
        reg.pick("alpah")
    with pytest.raises(ValueError, match=r"^unknown thing 'zzz'; choose from alpha, beta$"):
        reg.pick("zzz")
    assert "zzz" not in reg and len(reg) == 2 and list(reg) == ["alpha", "beta"]
    with pytest.raises(KeyError):
        reg["zzz"]


@pytest.mark.parametrize(
    ("name", "near"),
    [("ekff", ["ekf"]), ("pid", ["pi"]), ("duall", ["dual"]), ("bogus", []), ("gsf", ["gsf"]), ("lq", ["lqg"])],
)
def test_close_names(name, near):
    assert close_names(name, list(ESTIMATORS) + list(CONTROLLERS))[: len(near)] == near or not near
    if not near:
        assert close_names(name, list(ESTIMATORS) + list(CONTROLLERS)) == []


def test_unknown_name_message():
    assert unknown_name("controller", "pii", ("pi", "oracle")) == (
        "unknown controller 'pii'; did you mean 'pi'? choose from pi, oracle"
    )
