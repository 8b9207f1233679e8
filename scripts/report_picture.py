"""Regenerate docs/report.png, the README's picture of the episode report.

Runs ``graspview demo`` (the default episode) into a temporary folder (or takes ``--report``),
opens its report.html in headless Chromium through :mod:`graspview.report.browser` (the code the
layout tests use) at ``--width`` px and keeps the top ``--height`` px. Needs a Chromium (Debian:
apt-get install chromium). Usage: ``.venv/bin/python scripts/report_picture.py [--out PNG]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from PIL import Image

from graspview.commands.demo import demo_command
from graspview.demo import DemoConfig
from graspview.report.browser import screenshot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/report.png"))
    parser.add_argument("--width", type=int, default=1100)
    parser.add_argument("--height", type=int, default=2800)
    parser.add_argument("--report", type=Path, help="an existing demo report.html (else run one)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="graspview-report-picture-") as tmp:
        report = args.report
        if report is None:
            demo_command(DemoConfig(), Path(tmp) / "demo", quiet=True)
            report = Path(tmp) / "demo" / "report.html"
        shot = screenshot(report, Path(tmp) / "page.png", args.width, args.height)
        # A 256-colour palette keeps the picture small in the repository; the page is mostly flat.
        image = (
            Image.open(shot).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        image.save(args.out, optimize=True)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e3:.0f} kB)")


if __name__ == "__main__":
    main()
