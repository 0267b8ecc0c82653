"""The exported library on an emulated Cortex-M4F: ``make arm`` and ``make qemu`` in an exported folder, read.

The image (``templates/arm_main.c``, ``startup.c``, ``arm.ld``) runs the float32 build on mps2-an386 under
``qemu-system-arm -icount``: the virtual clock then advances a fixed time per instruction, so the SysTick
counts around ``pmsm_step``, calibrated by a loop of known length, give the instructions per step. This is
the instruction count, not a cycle count: a Cortex-M4F takes one cycle for most integer and single-precision
instructions, more for loads after stores, divisions (14 cycles for ``vdiv.f32``), ``vsqrt`` and taken
branches, and a flash with wait states adds more (docs/export.md says how the table's times are estimated).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

__all__ = ["APT_PACKAGES", "TOOLS", "arm_check", "missing_tools"]

#: The Debian packages that provide :data:`TOOLS` (CI installs them; ``make`` and a host C compiler too).
APT_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")
TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm", "make")


def missing_tools() -> list[str]:
    """The tools of :data:`TOOLS` not on the path.

    Returns
    -------
    list of str
        Their names, in :data:`TOOLS`' order; empty where ``make arm`` and ``make qemu`` can run
        (:data:`APT_PACKAGES` provides them on Debian).
    """
    return [t for t in TOOLS if shutil.which(t) is None]


def _run(target: str, folder: Path, timeout: float, check: bool = True) -> str:
    """``make -s target``'s output; a failure raises, except (``check=False``) a comparison beyond the
    tolerance, whose report is returned (the caller reads its ``ok``)."""
    done = subprocess.run(["make", "-s", target], cwd=folder, capture_output=True, text=True, timeout=timeout)
    compared = "instructions per step" in done.stdout
    if done.returncode != 0 and (check or not compared):
        raise RuntimeError(f"make {target} in {folder} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    return done.stdout


_SECTION = re.compile(r"^ (\.(?:text|rodata|data|bss)\S*)\s+0x[0-9a-f]+\s+0x([0-9a-f]+)\s+(\S+)$", re.M)


def _linked_sizes(map_text: str) -> tuple[int, int]:
    """Bytes of flash (code, constants, initial data) and of static RAM that the linker took for the library
    and what it pulls from the C and math libraries (newlib's libm, and errno from libc), from the map file;
    the harness (startup, arm_main, the bundled input) is left out."""
    flash = ram = 0
    for name, size, origin in _SECTION.findall(re.sub(r"\n\s+(?=0x[0-9a-f]+\s+0x[0-9a-f]+\s+\S)", " ", map_text)):
        if not (origin.endswith("pmsm_drive_arm.o") or "libm.a" in origin or "errno" in origin or "impure" in origin):
            continue
        n = int(size, 16)
        if name.startswith((".text", ".rodata", ".data")):
            flash += n
        if name.startswith((".data", ".bss")):
            ram += n
    return flash, ram


def arm_check(folder: str | os.PathLike[str], timeout: float = 300.0) -> dict:
    """Build the Cortex-M4F image of an exported folder and run it under qemu against the host float32 build.

    Parameters
    ----------
    folder
        A folder written by :func:`pmsm.export.export_library`.
    timeout
        Seconds allowed for each ``make`` target.

    Returns
    -------
    dict
        ``library`` and ``image``: ``text``, ``data``, ``bss`` [bytes] from ``arm-none-eabi-size`` (the library's
        object file alone, and the whole image with the math library and the test harness);
        ``flash_bytes``: what the linker took for the library and the math functions it calls (the harness left
        out); ``ram_bytes``: the state, those functions' static data and the library's stack bound (the sum of
        its functions' frames from ``-fstack-usage``, an upper bound); ``state_bytes``: ``sizeof(pmsm_state)``
        on the target; ``instructions_per_step``; ``steps``;
        ``max_relative``: per output column, the largest difference from the host float32 build relative to the
        column's largest magnitude; ``ok``: whether all are within the Makefile's tolerance.
    """
    folder = Path(folder)
    size_text = _run("arm", folder, timeout)
    sizes = {}
    for line in size_text.splitlines():
        m = re.match(r"\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+(\S+)", line)
        if m:
            key = "library" if m.group(4).endswith(".o") else "image"
            sizes[key] = {"text": int(m.group(1)), "data": int(m.group(2)), "bss": int(m.group(3))}
    report = _run("qemu", folder, timeout, check=False)
    rel = {m.group(1): float(m.group(2)) for m in re.finditer(r"^(\w+)\s+max \|difference\|.*: (\S+)$", report, re.M)}
    ips = re.search(r"instructions per step: (\d+)", report)
    worst = re.search(r"most instructions in one step: (\d+)", report)
    tail = (folder / "arm_out.txt").read_text().splitlines()[-1]
    fields = dict(zip(tail.split()[::2], map(int, tail.split()[1::2]), strict=True))
    flash, static_ram = _linked_sizes((folder / "pmsm_arm.map").read_text())
    stack = sum(int(line.split("\t")[1]) for line in (folder / "pmsm_drive_arm.su").read_text().splitlines())
    return {
        **sizes,
        "flash_bytes": flash,
        "ram_bytes": fields["state_bytes"] + static_ram + stack,
        "stack_bound_bytes": stack,
        "state_bytes": fields["state_bytes"],
        "instructions_per_step": int(ips.group(1)) if ips else None,
        "max_instructions_per_step": int(worst.group(1)) if worst else None,
        "steps": fields["steps"],
        "max_relative": rel,
        "ok": "tolerance" in report and ": ok" in report,
        "report": report,
    }
