"""The ``pmsm`` command line: :func:`main` is the entry point (:mod:`pmsm.cli.app`), and each module adds its
commands: :mod:`pmsm.cli.run` (scenarios, compare, simulate, estimate), :mod:`pmsm.cli.tune` (tune, bench),
:mod:`pmsm.cli.bound`, :mod:`pmsm.cli.drive`, :mod:`pmsm.cli.study` (study, report) and
:mod:`pmsm.cli.export`. The options they share are parsed in :mod:`pmsm.cli.options`.
"""

from pmsm.cli import run, tune  # noqa: F401  (their commands register themselves on import)
from pmsm.cli.app import app, command, main
from pmsm.cli.bound import bound_cmd
from pmsm.cli.drive import drive_cmd
from pmsm.cli.export import export_cmd
from pmsm.cli.study import register

__all__ = ["app", "main"]

command("bound")(bound_cmd)
command("drive")(drive_cmd)
register(app)
command("export")(export_cmd)
