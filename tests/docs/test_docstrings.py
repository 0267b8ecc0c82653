"""Public functions, classes and plug-in parameter records carry numpydoc sections (issue 21, item 5).

Every module of the package is walked; each public object defined there (listed in the module's ``__all__``
where it has one, else every name without a leading underscore) is parsed with numpydoc's own parser and
must have a summary, a ``Parameters`` entry for every parameter of its signature and, where it returns
something, a ``Returns`` (or ``Yields``) section. Fields of records (``NamedTuple``, dataclass, pydantic
model) are documented in the class's ``Parameters`` or ``Attributes`` section, or (pydantic) by the field's
``description``. The parameter factory of every plug-in record (its ``make_params``) is checked likewise.
Physical quantities state their unit in brackets: every float parameter or field in the modules of
:data:`STRICT_UNITS`, of a record factory and of a parameter record (``*Params``), and everywhere a
parameter whose name is in :data:`UNITS`.

A compiled kernel (``@kernel``, a numba dispatcher) is checked through its Python function (``py_func``).
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import importlib
import inspect
import pkgutil
import re
import textwrap
import typing
import warnings

from numpydoc.docscrape import ClassDoc, FunctionDoc

import pmsm

# Modules still to be documented (none now): a module may stand here only while it is being rewritten.
TODO_MODULES: set[str] = set()

# Not walked at all: running the CLI is all that importing it does.
NOT_MODULES = {"pmsm.__main__"}

# Modules whose every float parameter and float field must state a unit (``[-]`` for a pure number).
STRICT_UNITS = {"pmsm.model.params", "pmsm.model.dynamics"}

# Parameter names that always mean one physical quantity, and the unit their description must give (not ``J``:
# the estimators call a Jacobian so; the strict modules check the inertia).
UNITS = {
    "omega": "[rad/s]",
    "omega_ref": "[rad/s]",
    "theta": "[rad]",
    "T_L": "[N m]",
    "dt": "[s]",
    "u_max": "[V]",
    "i_alpha": "[A]",
    "i_beta": "[A]",
    "u_alpha": "[V]",
    "u_beta": "[V]",
    "Rs": "[ohm]",
    "Ls": "[H]",
    "Ld": "[H]",
    "Lq": "[H]",
    "Psi_pm": "[Wb]",
    "horizon_s": "[s]",
}

_UNIT = re.compile(r"\[[^\]]+\]")


def _modules() -> list[str]:
    names = [pmsm.__name__]
    names += [m.name for m in pkgutil.walk_packages(pmsm.__path__, prefix="pmsm.")]
    return sorted(n for n in names if n not in NOT_MODULES)


def _public(module) -> list[tuple[str, object]]:
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in vars(module) if not n.startswith("_")]
    out = []
    for name in names:
        obj = getattr(module, name)
        fn = getattr(obj, "py_func", obj)  # a numba dispatcher: its Python function
        if not (inspect.isfunction(fn) or inspect.isclass(fn)):
            continue  # constants, registries, plug-in record instances (their class is checked where defined)
        if getattr(fn, "__module__", None) != module.__name__:
            continue  # imported from elsewhere: checked there
        out.append((name, fn))
    return out


def _returns_value(fn) -> bool:
    """Whether ``fn`` returns something: its annotation, or where it has none, a ``return <value>`` in it."""
    ann = inspect.signature(fn).return_annotation
    if ann is not inspect.Signature.empty:
        return ann not in (None, "None", "NoReturn", "Never", type(None))
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    except (OSError, TypeError, SyntaxError):
        return False
    top = tree.body[0]
    for node in ast.walk(top):
        if node is not top and isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            continue
        if isinstance(node, ast.Return) and node.value is not None:
            return True
        if isinstance(node, ast.Yield | ast.YieldFrom):
            return True
    return False


def _documented(section) -> dict[str, tuple[str, str]]:
    """``name -> (type, description)`` of a parsed numpydoc section (``x, y : float`` names both)."""
    out = {}
    for p in section:
        for name in p.name.split(","):
            out[name.strip().lstrip("\\").lstrip("*")] = (p.type, " ".join(p.desc))
    return out


def _unit_problem(name: str, text: str, is_float: bool, strict: bool) -> str | None:
    if name in UNITS and UNITS[name] not in text:
        return f"{name!r} gives no unit {UNITS[name]}"
    if strict and is_float and not _UNIT.search(text):
        return f"{name!r} gives no unit in brackets ([-] for a pure number)"
    return None


def _is_float(annotation) -> bool:
    """Whether an annotation (a type, a string, or the ``ForwardRef`` a ``NamedTuple`` makes of one) is a float."""
    text = getattr(annotation, "__forward_arg__", annotation)
    text = text if isinstance(text, str) else getattr(text, "__name__", str(text))
    return text.replace(" ", "") in ("float", "float|None", "Optional[float]")


def _parse(kind, obj) -> tuple[object | None, str | None]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return kind(obj, config={"show_class_members": False}) if kind is ClassDoc else kind(obj), None
        except Exception as e:  # numpydoc refuses a malformed docstring
            return None, f"numpydoc cannot parse the docstring ({e})"


def _option_help(fn) -> dict[str, tuple[str, str]]:
    """A command's parameters documented where its user reads them: ``Annotated[..., typer.Option(help=...)]``.

    A typer command's docstring is its ``--help`` text, so its options are not repeated in a Parameters section.
    """
    try:
        hints = typing.get_type_hints(fn, include_extras=True)
    except Exception:  # an annotation that does not evaluate here: no typer options
        return {}
    out = {}
    for name, hint in hints.items():
        for meta in getattr(hint, "__metadata__", ()):
            text = getattr(meta, "help", None)
            if isinstance(text, str) and text.strip():
                out[name] = ("", text)
    return out


def _check_function(fn, strict: bool, method: bool = False) -> list[str]:
    if not (fn.__doc__ or "").strip():
        return ["no docstring"]
    doc, err = _parse(FunctionDoc, fn)
    if err:
        return [err]
    problems = []
    if not doc["Summary"]:
        problems.append("no summary")
    documented = _documented(doc["Parameters"]) | _documented(doc["Other Parameters"]) | _option_help(fn)
    params = list(inspect.signature(fn).parameters.values())
    if method and params and params[0].name in ("self", "cls"):
        params = params[1:]
    missing = [p.name for p in params if p.name not in documented]
    if missing:
        problems.append(f"Parameters lacks {', '.join(missing)}")
    for p in params:
        if p.name in documented:
            _, text = documented[p.name]
            bad = _unit_problem(p.name, f"{documented[p.name][0]} {text}", _is_float(p.annotation), strict)
            if bad:
                problems.append(bad)
    if _returns_value(fn) and not (doc["Returns"] or doc["Yields"]):
        problems.append("no Returns section")
    return problems


def _fields(cls) -> dict[str, tuple[object, str]] | None:
    """A record's fields, ``name -> (annotation, description given beside it)``, or None for other classes."""
    if hasattr(cls, "model_fields"):  # pydantic
        return {n: (f.annotation, f.description or "") for n, f in cls.model_fields.items()}
    if dataclasses.is_dataclass(cls):
        return {f.name: (f.type, "") for f in dataclasses.fields(cls)}
    if issubclass(cls, tuple) and hasattr(cls, "_fields"):  # NamedTuple
        ann = getattr(cls, "__annotations__", {})
        return {n: (ann.get(n), "") for n in cls._fields}
    return None


def _check_class(cls, strict: bool) -> list[str]:
    own = (cls.__doc__ or "").strip()
    if not own or own == getattr(cls.__base__, "__doc__", None) or re.fullmatch(rf"{cls.__name__}\(.*\)", own):
        return ["no docstring"]  # none, the base class's, or the one NamedTuple and dataclass write
    doc, err = _parse(ClassDoc, cls)
    if err:
        return [err]
    problems = []
    if not doc["Summary"]:
        problems.append("no summary")
    documented = _documented(doc["Parameters"]) | _documented(doc["Attributes"])
    fields = _fields(cls)
    if fields is not None:
        missing = [n for n, (_, desc) in fields.items() if n not in documented and not desc]
        if missing:
            problems.append(f"Parameters/Attributes lacks fields {', '.join(missing)}")
        for name, (ann, desc) in fields.items():
            text = " ".join(documented.get(name, ("", ""))) + " " + desc
            bad = _unit_problem(name, text, _is_float(ann), strict)
            if bad:
                problems.append(bad)
    elif "__init__" in vars(cls) and inspect.isfunction(vars(cls)["__init__"]):
        init = vars(cls)["__init__"]
        params = [p for p in list(inspect.signature(init).parameters.values())[1:]]
        init_doc = _documented(FunctionDoc(init)["Parameters"]) if init.__doc__ else {}
        missing = [p.name for p in params if p.name not in documented and p.name not in init_doc]
        if missing:
            problems.append(f"Parameters lacks {', '.join(missing)}")
    # its own public methods and properties
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(member, property):
            if not (member.__doc__ or "").strip():
                problems.append(f"property {name}: no docstring")
            continue
        fn = member.__func__ if isinstance(member, staticmethod | classmethod) else member
        fn = getattr(fn, "py_func", fn)
        if inspect.isfunction(fn):
            problems += [f"{name}: {p}" for p in _check_function(fn, strict, method=True)]
    return problems


def _record_factories(module) -> list[tuple[str, object]]:
    """The parameter factories (``make_params``) of the plug-in records defined in ``module``.

    A record's options reach the user as ``--eopt``/``--copt`` and study keys, so its factory documents each
    with its unit, strictly. The records' compiled ``init``/``step`` functions implement the contracts that
    :mod:`pmsm.plugins.contracts` documents once, and are not asked to repeat them.
    """
    from pmsm.plugins.contracts import Controller, Estimator, Plant

    out = []
    for name, obj in vars(module).items():
        if isinstance(obj, Estimator | Controller | Plant):
            fn = obj.make_params
            while isinstance(fn, functools.partial):
                fn = fn.func
            fn = getattr(fn, "py_func", fn)
            if inspect.isfunction(fn) and fn.__module__ == module.__name__:
                out.append((f"{name}.make_params", fn))
    return out


def _offenders(module_name: str) -> list[str]:
    module = importlib.import_module(module_name)
    strict = module_name in STRICT_UNITS
    out = []
    for name, obj in _public(module):
        if inspect.isclass(obj):  # a plug-in's parameter record (``PIParams``) is strict about units anywhere
            problems = _check_class(obj, strict or name.endswith("Params"))
        else:
            problems = _check_function(obj, strict)
        out += [f"{module_name}:{name}: {p}" for p in problems]
    for name, fn in _record_factories(module):
        out += [f"{module_name}:{name}: {p}" for p in _check_function(fn, strict=True)]
    return out


MODULES = _modules()


def test_todo_modules_exist():
    """The list of modules still to be done names only modules that exist, so it cannot rot."""
    assert TODO_MODULES <= set(MODULES), sorted(TODO_MODULES - set(MODULES))


def test_public_objects_carry_numpydoc_sections():
    offenders = [o for m in MODULES if m not in TODO_MODULES for o in _offenders(m)]
    assert not offenders, f"{len(offenders)} docstring problems:\n" + "\n".join(offenders)


def test_the_check_finds_what_is_missing():
    """The checker itself: a summary-only docstring fails on its parameters, unit and return value."""

    def f(omega: float, n: int) -> float:
        """Something."""
        return omega * n

    def g(omega: float, n: int) -> float:
        """Something.

        Parameters
        ----------
        omega : float
            Electrical speed [rad/s].
        n : int
            A count.

        Returns
        -------
        float
            The product.
        """
        return omega * n

    assert _check_function(f, strict=True) == ["Parameters lacks omega, n", "no Returns section"]
    assert _check_function(g, strict=True) == []
    g.__doc__ = g.__doc__.replace(" [rad/s]", "")
    assert _check_function(g, strict=False) == ["'omega' gives no unit [rad/s]"]

    class DemoParams(typing.NamedTuple):
        """A record.

        Attributes
        ----------
        gain : float
            A gain.
        """

        gain: float
        n: int

    assert _check_class(DemoParams, strict=True) == [
        "Parameters/Attributes lacks fields n",
        "'gain' gives no unit in brackets ([-] for a pure number)",
    ]
