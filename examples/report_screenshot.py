"""Render a study's HTML report and take a screenshot of its first screen with headless Chromium (docs/studies.md).

    python examples/report_screenshot.py [docs/results/baseline_study] [docs/figures/report.png]

Needs Debian's ``chromium``; the browser runs offline with a fresh profile.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from pmsm.report.html import write_report

FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
)  # fmt: skip


def main() -> None:
    store = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results/baseline_study")
    png = Path(sys.argv[2] if len(sys.argv) > 2 else "docs/figures/report.png")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("chromium not found: apt-get install chromium")
    with tempfile.TemporaryDirectory() as tmp:
        page = write_report(store, Path(tmp) / "report.html")
        subprocess.run(
            [chromium, *FLAGS, f"--user-data-dir={tmp}/profile", "--window-size=1400,1600",
             f"--screenshot={png.resolve()}", page.resolve().as_uri()],
            check=True, capture_output=True, timeout=300,
        )  # fmt: skip
    print(f"wrote {png}")


if __name__ == "__main__":
    main()
