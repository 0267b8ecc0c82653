"""The ``pmsm`` command line (typer).

Contract (:func:`main`): every user error (a bad name, number, file, path, size or configuration) is one
line on stderr, ``error: ...``, with exit code 2 and no traceback, and is found before any work starts, so
that it never lands after a progress line and never leaves a file behind. Ctrl-C prints one line,
``interrupted; <what was kept>``, exit code 130. Progress goes to stderr (:mod:`pmsm.io.console`), results
to stdout, so ``--json`` output stays parseable.

Start-up: this module imports only typer; a command imports what it needs when it runs (numba, the
plug-ins it uses, pyarrow, matplotlib), and names and descriptions come from the light registries
(:mod:`pmsm.plugins.registry`). ``benchmarks/startup.py`` measures it.

The commands live in the modules of :mod:`pmsm.cli` (each adds itself to :data:`app` with :func:`command`, which
turns Ctrl-C into the one-line message); the options they share are parsed and checked in one place,
:mod:`pmsm.cli.options`; the reusable checks are library functions: :mod:`pmsm.io.paths` (output paths) and
:func:`pmsm.loop.simulation.check_memory`.
"""

from __future__ import annotations

import functools
import re
import signal
import sys
from collections.abc import Callable
from typing import Annotated, Any

import typer

from pmsm import __version__
from pmsm.io.console import INTERRUPT

__all__ = ["SESSION", "UserError", "app", "command", "fail", "main"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    help="Sensorless PMSM drives: Monte Carlo studies of Bayesian estimators and (dual) LQG control.",
)

#: exit codes: user error, interrupted (128 + SIGINT, as a shell reports it)
EXIT_USER, EXIT_INTERRUPTED = 2, 130


class UserError(Exception):
    """A problem with what the user gave; printed as one line, exit code 2."""


class CommandInterruptedError(Exception):
    """Ctrl-C inside a command (click would print a bare newline for a KeyboardInterrupt)."""


class _Session:
    """What an interruption leaves behind, kept up to date by the running command for the Ctrl-C line."""

    kept = "nothing was written"
    interrupted = False  # a Ctrl-C arrived (numba's compiler can swallow the KeyboardInterrupt, then fail)


SESSION = _Session()


def fail(msg: str) -> None:
    """Stop the command with one line on stderr and exit code 2 (:class:`UserError`, caught by :func:`main`).

    Parameters
    ----------
    msg : str
        What is wrong and how to mend it.
    """
    raise UserError(msg)


def command(name: str, target: typer.Typer | None = None) -> Callable:
    """``app.command(name)`` (or ``target``'s) whose Ctrl-C becomes :class:`CommandInterruptedError`.

    One line in :func:`main`; a ``KeyboardInterrupt`` that carries ``kept`` (a study's) says what was kept.

    Parameters
    ----------
    name : str
        The command's name.
    target : typer.Typer, optional
        The app to register it in (default the ``pmsm`` app).

    Returns
    -------
    callable
        The decorator.
    """

    def register(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def run(*args: Any, **kwargs: Any) -> Any:
            SESSION.kept = "nothing was written"
            try:
                return fn(*args, **kwargs)
            except KeyboardInterrupt as e:
                if getattr(e, "kept", None):
                    SESSION.kept = e.kept
                raise CommandInterruptedError() from None

        return (target or app).command(name)(run)

    return register


def _version(value: bool) -> None:
    if value:
        typer.echo(f"pmsm {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="print the version and exit")
    ] = False,
) -> None:
    """Sensorless PMSM drives: Monte Carlo studies of Bayesian estimators and (dual) LQG control."""


def _print_table(title: str, columns: list, rows: list[list[str]], wide: bool) -> None:
    from pmsm.io.console import render_table, table_width

    typer.echo(render_table(title, columns, rows, width=table_width(), wide=wide))


# --- the entry point -----------------------------------------------------------------------------------------------


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) if str(e).strip() else type(e).__name__
    return text if len(text) <= 400 else text[:397] + "..."


def _given(args: list[str], opts: list[str]) -> str | None:
    """The text given on the command line for an option (``--opt value`` or ``--opt=value``; the last one given
    wins, as for click)."""
    for i, a in reversed(list(enumerate(args))):
        for o in opts:
            if a == o and i + 1 < len(args):
                return args[i + 1]
            if a.startswith(o + "="):
                return a[len(o) + 1 :]
    return None


_KINDS = (("integer", "a whole number"), ("float", "a number"), ("number", "a number"), ("bool", "true or false"))


def _click_message(e: Exception, args: list[str]) -> str:
    """A click usage error in one line, with close names only (click's own guesses include far ones)."""
    from pmsm.plugins.registry import close_names

    ctx = getattr(e, "ctx", None)
    where = getattr(ctx, "command_path", None) or "pmsm"  # e.g. "pmsm study run"
    name = type(e).__name__
    param = getattr(e, "param", None)
    if name == "BadParameter" and param is not None and getattr(param, "opts", None):
        value = _given(args, list(param.opts))
        text = e.format_message().lower()  # type: ignore[attr-defined]
        kind = next((k for word, k in _KINDS if word in text), "")
        if value is not None and kind:
            return f"{param.opts[0]} takes {kind}, got {value!r} (see `{where} --help`)"
    if name == "NoSuchOption" and ctx is not None:
        opt = e.option_name  # type: ignore[attr-defined]
        known = sorted({o for p in ctx.command.params for o in (*p.opts, *p.secondary_opts) if o.startswith("--")})
        near = close_names(opt.lstrip("-"), [o.lstrip("-") for o in known], n=2)
        hint = f"; did you mean {' or '.join('--' + n for n in near)}?" if near else ""
        return f"unknown option {opt} for `{where}`{hint} (see `{where} --help`)"
    if name == "UsageError" and ctx is not None and "No such command" in e.format_message():  # type: ignore[attr-defined]
        m = re.search(r"No such command '(.*?)'", e.format_message())  # type: ignore[attr-defined]
        cmd = m.group(1) if m else "?"
        names = sorted(ctx.command.commands)  # type: ignore[attr-defined]
        near = close_names(cmd, names, n=2)
        hint = f"did you mean {' or '.join(near)}? " if near else ""
        return f"unknown command {cmd!r}; {hint}the commands are {', '.join(names)} (see `pmsm --help`)"
    msg = " ".join(e.format_message().split())  # type: ignore[attr-defined]
    return f"{msg} (see `{where} --help`)"


#: What to lower when a command runs out of memory that its checks could not foresee.
_MEMORY_FIX = {
    "compare": "lower --runs or --horizon",
    "tune": "lower --runs or --horizon, or give fewer grid values",
    "bound": "lower --runs or --horizon",
    "simulate": "lower --horizon",
    "estimate": "split the recording into smaller files",
    "bench": "lower --batch-runs or --steps",
    "study": "lower the study's runs or chunk_runs",
}


def _note_interrupts():
    """Record each Ctrl-C in :data:`SESSION` before raising it as usual; returns the handler it replaced (None
    off the main thread, where no handler can be set). A KeyboardInterrupt raised inside numba's compiler is
    caught by a ctypes callback, and the compiler then fails with a RuntimeError: the flag says what it was."""

    def handler(signum, frame):
        SESSION.interrupted = INTERRUPT.pending = True
        raise KeyboardInterrupt

    try:
        return signal.signal(signal.SIGINT, handler)
    except ValueError:
        return None


def _quiet_interrupts(hook):
    """``sys.unraisablehook`` that drops a KeyboardInterrupt (raised where it cannot propagate, see
    :class:`pmsm.io.console._Interrupt`; Python would print its traceback) and passes anything else to ``hook``."""

    def quiet(unraisable) -> None:
        if not isinstance(unraisable.exc_value, KeyboardInterrupt):
            hook(unraisable)

    return quiet


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the app; every user error becomes one line on stderr and exit code 2, Ctrl-C one line
    and exit code 130.

    Click's exceptions are recognised by their interface (``format_message``, ``exit_code``) because typer
    releases differ in whether they vendor click.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).
    """
    command_ = typer.main.get_command(app)
    args = sys.argv[1:] if argv is None else list(argv)
    if not args:
        args = ["--help"]
    SESSION.interrupted = INTERRUPT.pending = False
    previous, unraisable = _note_interrupts(), sys.unraisablehook
    sys.unraisablehook = _quiet_interrupts(unraisable)
    try:
        rv = command_.main(args=args, prog_name="pmsm", standalone_mode=False)
    except CommandInterruptedError:
        print(f"interrupted; {SESSION.kept}", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
    except (UserError, ValueError) as e:  # RecordedDataError and pydantic's ValidationError are ValueErrors
        print(f"error: {_one_line(e)}", file=sys.stderr)
        sys.exit(EXIT_USER)
    except MemoryError:
        fix = _MEMORY_FIX.get(args[0] if args else "", "ask for less work")
        print(f"error: out of memory; {fix}", file=sys.stderr)
        sys.exit(EXIT_USER)
    except OSError as e:  # the file system refused a write the checks could not foresee (disk full, ...)
        from pmsm.io.files import WriteError
        from pmsm.io.paths import write_mend

        if isinstance(e, WriteError):  # names the file being written and the mend already
            print(f"error: {e}", file=sys.stderr)
        else:
            where = f"{e.filename}: " if e.filename else ""
            print(f"error: {where}{e.strerror or _one_line(e)}; {write_mend(e.errno)}", file=sys.stderr)
        sys.exit(EXIT_USER)
    except Exception as e:
        if SESSION.interrupted or type(e).__name__ == "Abort":  # the error is the interruption's echo
            print(f"interrupted; {SESSION.kept}", file=sys.stderr)
            sys.exit(EXIT_INTERRUPTED)
        if hasattr(e, "format_message") and hasattr(e, "exit_code"):
            print(f"error: {_click_message(e, args)}", file=sys.stderr)
            sys.exit(EXIT_USER)
        raise
    finally:
        sys.unraisablehook = unraisable
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if rv == EXIT_INTERRUPTED:  # Ctrl-C while click was still parsing
        print(f"interrupted; {SESSION.kept}", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
    if isinstance(rv, int) and rv != 0:
        sys.exit(rv)
