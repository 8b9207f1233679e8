"""The command line: fast start-up (no heavy imports for --help) and the listing commands."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from graspview.cli import app

HEAVY = ("numpy", "scipy", "mujoco", "torch", "transformers", "numba", "cv2", "matplotlib")


def test_help_imports_no_heavy_library() -> None:
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from graspview.cli import app\n"
        "r = CliRunner().invoke(app, ['--help'])\n"
        "assert r.exit_code == 0, r.output\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"--help imported heavy modules: {out.stdout.strip()}"


@pytest.mark.parametrize("command", ["perf", "backends", "scene", "bench", "demo"])
def test_subcommand_help(command: str) -> None:
    result = CliRunner().invoke(app, [command, "--help"])
    assert result.exit_code == 0, result.output


def test_backends_json_lists_stages_with_availability() -> None:
    result = CliRunner().invoke(app, ["backends", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output)
    assert rows, "no backend is registered"
    for row in rows:
        assert set(row) >= {"stage", "name", "available", "extra", "summary"}
        assert isinstance(row["available"], bool)


def test_bench_protocol_commands_match_the_protocols() -> None:
    from graspview.bench.protocols import ALL, PROTOCOLS
    from graspview.cli import PAPER_PROTOCOLS

    assert set(PAPER_PROTOCOLS) == {*PROTOCOLS, ALL}
    for name in PAPER_PROTOCOLS:
        result = CliRunner().invoke(app, ["bench", name, "--help"])
        assert result.exit_code == 0, result.output
