"""Hostile input and faults (issue 17): a careless or hostile user against every command, and
faulty backends against the episode. The suite generates the probe table in the README.

Every CLI probe runs the real command line (``graspview.cli.app``, in-process) in a fresh copy of
a sandbox of bad files the tests make themselves, and checks: no traceback on the terminal, the
documented exit code (``graspview.boundary``), a message naming the problem, and the sandbox
unchanged (no file overwritten, nothing half-written, no output folder left behind) unless the
probe is one that must write. Episode probes inject one faulty backend (NaN or infinite scores,
the wrong number of scores, NaN points, a 10x10 mask, raising backends, a NaN robot pose) into a
small deterministic world (tests/hostile_world.py) and check the specific status and that no
motion was commanded to a view the feasibility check rejected.

``GRASPVIEW_UPDATE_PROBE_TABLE=1 pytest tests/test_hostile.py`` rewrites the README's table; the
last test fails when the README's table differs from what the suite measured.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from graspview.cli import app

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
EXAMPLE_CELL = ROOT / "examples" / "cell.example.toml"
APC = ROOT.parent / "shared" / "data" / "apc16-shelf-dev"
TABLE_START, TABLE_END = "<!-- probe-table:start -->", "<!-- probe-table:end -->"
STAGING = ".graspview-staging-"


class _Rows(list):  # type: ignore[type-arg]
    """One row per probe, filled as the probes run; the last test turns them into the README
    table. With ``GRASPVIEW_PROBE_ROWS=FILE`` every row is also appended to FILE (JSON lines), to
    tabulate a run against other sources (e.g. the code before issue 17)."""

    def append(self, row: Any) -> None:
        super().append(row)
        target = os.environ.get("GRASPVIEW_PROBE_ROWS")
        if target:
            with open(target, "a", encoding="utf-8") as f:
                f.write(json.dumps(row) + "\n")


ROWS: list[dict[str, Any]] = _Rows()


# --- the sandbox of bad files --------------------------------------------------------------------
def _png_header(width: int, height: int) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    idat = chunk(b"IDAT", zlib.compress(b"\x00" * 64))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + idat + chunk(b"IEND", b"")


def _pose(t: list[float]) -> list[list[float]]:
    return [[1.0, 0, 0, t[0]], [0, -1.0, 0, t[1]], [0, 0, -1.0, t[2]], [0, 0, 0, 1.0]]


def _cell(**replace: str) -> str:
    """The example cell with ``key = value`` lines replaced (key: 'section.key')."""
    text = EXAMPLE_CELL.read_text()
    for key, value in replace.items():
        if key == "T_ee_cam.matrix":  # a multi-line array
            text, n = re.subn(
                r"^matrix = \[.*?^\]", f"matrix = {value}", text, count=1, flags=re.M | re.S
            )
            assert n == 1
            continue
        section, _, name = key.rpartition(".")
        pattern = re.compile(rf"^({re.escape(name)}\s*=\s*)(\[[^\]]*\]|[^#\n]*)", re.M)
        start = text.index(f"[{section}]") if section else 0
        head, tail = text[:start], text[start:]
        tail, n = pattern.subn(lambda m, v=value: m.group(1) + v + " ", tail, count=1)
        assert n == 1, key
        text = head + tail
    return text


def _build_sandbox(base: Path, recording: Path, views: Path) -> None:
    rng = np.random.default_rng(17)
    H, W = 120, 160
    Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(base / "rgb.png")
    Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(base / "rgb_b.png")
    Image.fromarray(rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)).save(base / "small.png")
    Image.fromarray(np.full((H, W), 500, np.uint16)).save(base / "gray16.png")
    (base / "garbage.png").write_bytes(rng.integers(0, 255, 400, dtype=np.uint8).tobytes())
    (base / "trunc.png").write_bytes((base / "rgb.png").read_bytes()[:120])
    (base / "bomb.png").write_bytes(_png_header(15000, 15000))  # 225 Mpx
    (base / "bomb200.png").write_bytes(_png_header(14143, 14143))  # the 200 Mpx
    (base / "big100.png").write_bytes(_png_header(10000, 10000))  # under Pillow's limit
    (base / "text.png").write_text("not an image")
    depth = np.full((H, W), 500, np.uint16)
    depth[40:80, 60:100] = 440
    Image.fromarray(depth).save(base / "depth.png")
    Image.fromarray(depth[::2, ::2].copy()).save(base / "depth_small.png")
    Image.fromarray(rng.integers(0, 255, (H, W, 3), dtype=np.uint8)).save(base / "depth_rgb.png")
    Image.fromarray(np.full((H, W), 60000, np.uint16)).save(base / "depth_far.png")
    Image.fromarray(np.zeros((H, W), np.uint16)).save(base / "depth_zero.png")
    np.save(base / "depth.npy", np.full((H, W), 0.5, np.float32))
    np.save(base / "depth_obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    np.save(base / "depth_3d.npy", np.ones((2, H, W), np.float32))
    np.save(base / "depth_nan.npy", np.full((H, W), np.nan, np.float32))
    K = [[150.0, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]]
    intr = {
        "K.json": {"K": K, "width": W, "height": H},
        "K_nan.json": {"K": [[float("nan"), 0, 80], [0, 150, 60], [0, 0, 1]]},
        "K_neg.json": {"fx": -150, "fy": 150, "cx": 80, "cy": 60},
        "K_shape.json": {"K": [[1, 2], [3, 4]]},
        "K_pp.json": {"fx": 150, "fy": 150, "cx": 900, "cy": 60},
        "K_size.json": {"K": K, "width": 640, "height": 480},
        "K_text.json": {"fx": "a", "fy": 150, "cx": 80, "cy": 60},
        "K_empty.json": {},
        "K_width_str.json": {"K": K, "width": "wide", "height": H},
    }
    for name, value in intr.items():
        (base / name).write_text(json.dumps(value))
    (base / "K_bad.json").write_text("{ not json")
    (base / "meta_bad.mat").write_bytes(rng.integers(0, 255, 300, dtype=np.uint8).tobytes())
    (base / "K_dir").mkdir()
    poses = {
        "poses.json": [_pose([0.5, 0.0, 0.5]), _pose([0.5, 0.05, 0.5])],
        "poses_nan.json": [_pose([float("nan"), 0, 0.5]), _pose([0.5, 0.05, 0.5])],
        "poses_nonrigid.json": [[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]] * 2,
        "poses_mm.json": [_pose([500.0, 0.0, 500.0]), _pose([500.0, 50.0, 500.0])],
        "poses_one.json": [_pose([0.5, 0.0, 0.5])],
        "poses_keys.json": {"T_base_cam": {"other.png": _pose([0, 0, 0])}},
    }
    for name, value in poses.items():
        (base / name).write_text(json.dumps(value))
    (base / "poses_bad.json").write_text("[[1, 2,")
    (base / "poses_null.json").write_text("null")
    mask = np.zeros((H, W), np.uint8)
    mask[20:100, 30:130] = 255
    Image.fromarray(mask).save(base / "ws.png")
    Image.fromarray(np.zeros((H, W), np.uint8)).save(base / "ws_empty.png")
    Image.fromarray(mask[::2, ::2].copy()).save(base / "ws_small.png")
    (base / "ws_garbage.png").write_bytes(b"\x89PNG garbage")
    (base / "afile").write_text("a plain file, not a folder")
    (base / "userdir").mkdir()
    (base / "userdir" / "notes.txt").write_text("the user's own file")
    (base / "cell.toml").write_text(EXAMPLE_CELL.read_text())
    shutil.copytree(recording, base / "rec")
    shutil.copytree(views, base / "views")


@pytest.fixture(scope="module")
def sandbox_base(tmp_path_factory, small_recording: Path, small_views_folder: Path) -> Path:
    base = tmp_path_factory.mktemp("hostile") / "base"
    base.mkdir()
    _build_sandbox(base, small_recording, small_views_folder)
    return base


def _snapshot(root: Path) -> dict[str, str]:
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "<dir>"
    return out


# --- probes -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Probe:
    """``argv`` run in a copy of the sandbox; ``setup(root)`` edits the copy first; ``code``:
    the exit code the command must give; ``says``: a regex the terminal must show; ``writes``:
    paths (relative to the sandbox) the command may create or replace; ``patch``: a callable
    given ``monkeypatch`` (fault injection)."""

    command: str
    case: str
    argv: tuple[str, ...]
    code: int
    says: str = ""
    setup: Callable[[Path], None] | None = None
    writes: tuple[str, ...] = ()
    patch: Callable[[Any], None] | None = None
    needs: str = ""  # "apc": the real posed views of shared/data


def _edit_json(rel: str, edit: Callable[[Any], Any]) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        path = root / rel
        path.write_text(json.dumps(edit(json.loads(path.read_text()))))

    return setup


def _write(rel: str, data: bytes | str) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data) if isinstance(data, bytes) else path.write_text(data)

    return setup


def _remove(rel: str) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        path = root / rel
        shutil.rmtree(path) if path.is_dir() else path.unlink()

    return setup


def _chain(*steps: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        for step in steps:
            step(root)

    return setup


PROBES: list[Probe] = []


def _add(
    command: str, case: str, argv: list[str], code: int = 2, says: str = "", **kw: Any
) -> None:
    PROBES.append(Probe(command, case, tuple(argv), code, says, **kw))


# demo: every option checked before anything runs or is created
DEMO = ["demo", "--out", "dout", "--quiet"]
for case, extra, says in [
    ("query names no target", ["--query", "the purple elephant"], "names none of the eight"),
    ("empty query", ["--query", ""], "query is empty"),
    ("blank query", ["--query", "   "], "query is empty"),
    ("5000-character query", ["--query", "x" * 5000], "names none"),
    ("unicode query", ["--query", "the \u2603 snowman \u0000"], "names none"),
    ("--nbv -1", ["--nbv", "-1"], "--nbv"),
    ("--nbv 0", ["--nbv", "0"], "--nbv"),
    ("--nbv 21", ["--nbv", "21"], "--nbv"),
    ("--nbv 1000000", ["--nbv", "1000000"], "--nbv"),
    ("--nbv abc", ["--nbv", "abc"], "Invalid value"),
    ("--distance 0.1", ["--distance", "0.1"], "unreachable camera distance"),
    ("--distance 0", ["--distance", "0"], "unreachable camera distance"),
    ("--distance -0.5", ["--distance", "-0.5"], "unreachable camera distance"),
    ("--distance nan", ["--distance", "nan"], "finite"),
    ("--distance inf", ["--distance", "inf"], "finite"),
    ("--distance 5", ["--distance", "5"], "unreachable camera distance"),
    ("--distance 0.81", ["--distance", "0.81"], "unreachable camera distance"),
    ("--distance abc", ["--distance", "abc"], "Invalid value"),
    ("--occlusion extreme", ["--occlusion", "extreme"], "Invalid value"),
    ("--mode stereo", ["--mode", "stereo"], "Invalid value"),
    ("--seed -1", ["--seed", "-1"], "--seed"),
    ("unknown geometry", ["--geometry", "nope"], "unknown geometry backend 'nope'"),
    ("unknown grounding", ["--grounding", "nope"], "unknown grounding backend"),
    ("unknown segmentation", ["--segmentation", "nope"], "unknown segmentation backend"),
    ("a geometry name as scorer", ["--scorer", "vggt"], "unknown scorer backend 'vggt'"),
    ("unknown planner", ["--planner", "nope"], "unknown planner backend"),
    ("empty geometry name", ["--geometry", ""], "unknown geometry backend"),
    ("missing extra (vggt)", ["--geometry", "vggt"], r"graspview\[models\]"),
    ("missing extra (graspnet)", ["--planner", "graspnet"], r"pip install"),
    ("a segmenter as geometry", ["--segmentation", "vggt"], "unknown segmentation backend"),
    ("--scale foo", ["--scale", "foo"], "scale must be one of"),
    ("--scale empty", ["--scale", ""], "scale must be one of"),
    ("rgbd with unknown planner", ["--mode", "rgbd", "--planner", "nope"], "unknown planner"),
    ("sv with --nbv -1", ["--mode", "sv", "--nbv", "-1"], "--nbv"),
    ("unknown option", ["--fast"], "No such option"),
]:
    _add("demo", case, DEMO + extra, says=says)
for case, argv, says in [
    ("--out is a file", ["demo", "--out", "afile"], "is a file"),
    ("--out below a file", ["demo", "--out", "afile/sub"], "is a file"),
    ("--out not creatable", ["demo", "--out", "/proc/graspview-probe/x"], "cannot be written"),
    ("--record is a file", ["demo", "--out", "dout", "--record", "afile"], "is a file"),
    ("--record equals --out", ["demo", "--out", "dout", "--record", "dout"], "recording folder"),
    ("--out inside --record", ["demo", "--out", "rec/out", "--record", "rec"], "inside"),
    ("--record holds other files", ["demo", "--out", "dout", "--record", "userdir"], "not empty"),
]:
    _add("demo", case, [*argv, "--quiet"], says=says)

# scene
for case, extra, says in [
    ("unknown target", ["--target", "elephant"], "elephant"),
    ("a distractor as target", ["--target", "soda_can"], "distractor"),
    ("empty target", ["--target", ""], "''"),
    ("--occlusion x", ["--occlusion", "x"], "Invalid value"),
    ("--distance 0.1", ["--distance", "0.1"], "unreachable"),
    ("--distance nan", ["--distance", "nan"], "finite"),
    ("--distance -1", ["--distance", "-1"], "unreachable"),
    ("--seed -5", ["--seed", "-5"], "--seed"),
    ("--out is a file", ["--out", "afile"], "is a file"),
    ("--out below a file", ["--out", "afile/x"], "is a file"),
]:
    argv = ["scene", *extra] if "--out" in extra else ["scene", "--out", "sout", *extra]
    _add("scene", case, argv, says=says)

# grasp, RGB-D path
GRASP = [
    "grasp",
    "--intrinsics",
    "K.json",
    "--prompt-box",
    "60",
    "40",
    "100",
    "80",
    "--out",
    "gout",
]


def _grasp(rgb: str = "rgb.png", depth: str | None = "depth.png", *extra: str) -> list[str]:
    argv = [*GRASP, "--rgb", rgb]
    if depth is not None:
        argv += ["--depth", depth]
    return argv + list(extra)


def _replace_opt(argv: list[str], option: str, values: list[str]) -> list[str]:
    i = argv.index(option)
    n = {"--prompt-box": 4, "--prompt-point": 2}.get(option, 1)
    return argv[:i] + ([option, *values] if values else []) + argv[i + 1 + n :]


for case, argv, says in [
    ("missing colour image", _grasp("nope.png"), "colour image file does not exist"),
    ("colour image is a folder", _grasp("K_dir"), "not a file"),
    ("random bytes as PNG", _grasp("garbage.png"), "cannot read the colour image"),
    ("truncated PNG", _grasp("trunc.png"), "cannot read the colour image"),
    ("225-Mpx PNG (decompression bomb)", _grasp("bomb.png"), "too large to decode safely"),
    ("100-Mpx PNG header", _grasp("big100.png"), "100 Mpx.*refused"),
    ("200-Mpx PNG (decompression bomb)", _grasp("bomb200.png"), "too large to decode safely"),
    ("text file as PNG", _grasp("text.png"), "cannot read the colour image"),
    ("16-bit depth as colour", _grasp("gray16.png"), "single-channel"),
    ("no --rgb", [*GRASP, "--depth", "depth.png"], "Missing option"),
    ("missing depth", _grasp("rgb.png", "nope.png"), "depth image file does not exist"),
    ("depth of another size", _grasp("rgb.png", "depth_small.png"), "registered"),
    ("colour image as depth", _grasp("rgb.png", "depth_rgb.png"), "single-channel"),
    ("depth in wrong units", _grasp("rgb.png", "depth_far.png"), "other units"),
    ("depth all zero", _grasp("rgb.png", "depth_zero.png"), "no valid"),
    ("pickled object .npy depth", _grasp("rgb.png", "depth_obj.npy"), "cannot read the depth"),
    ("3-D .npy depth", _grasp("rgb.png", "depth_3d.npy"), "2-D"),
    ("NaN .npy depth", _grasp("rgb.png", "depth_nan.npy"), "no valid"),
    ("random bytes as depth", _grasp("rgb.png", "garbage.png"), "cannot read the depth"),
    ("--depth-scale 0", _grasp("rgb.png", "depth.png", "--depth-scale", "0"), "positive"),
    ("--depth-scale -1", _grasp("rgb.png", "depth.png", "--depth-scale", "-1"), "positive"),
    ("--depth-scale nan", _grasp("rgb.png", "depth.png", "--depth-scale", "nan"), "positive"),
    ("--depth-scale inf", _grasp("rgb.png", "depth.png", "--depth-scale", "inf"), "positive"),
    ("no intrinsics", _replace_opt(_grasp(), "--intrinsics", []), "missing intrinsics"),
    ("missing intrinsics file", _replace_opt(_grasp(), "--intrinsics", ["no.json"]), "not exist"),
    ("NaN in K", _replace_opt(_grasp(), "--intrinsics", ["K_nan.json"]), "NaN"),
    ("negative focal length", _replace_opt(_grasp(), "--intrinsics", ["K_neg.json"]), "focal"),
    (
        "intrinsics not JSON",
        _replace_opt(_grasp(), "--intrinsics", ["K_bad.json"]),
        "not valid JSON",
    ),
    ("2x2 K", _replace_opt(_grasp(), "--intrinsics", ["K_shape.json"]), "shape"),
    ("principal point outside", _replace_opt(_grasp(), "--intrinsics", ["K_pp.json"]), "principal"),
    (
        "intrinsics of another size",
        _replace_opt(_grasp(), "--intrinsics", ["K_size.json"]),
        "640x480",
    ),
    ("fx as text", _replace_opt(_grasp(), "--intrinsics", ["K_text.json"]), "numbers"),
    (
        "empty intrinsics object",
        _replace_opt(_grasp(), "--intrinsics", ["K_empty.json"]),
        "no intrinsics",
    ),
    (
        "random bytes as meta.mat",
        _replace_opt(_grasp(), "--intrinsics", ["meta_bad.mat"]),
        "MATLAB",
    ),
    ("intrinsics is a folder", _replace_opt(_grasp(), "--intrinsics", ["K_dir"]), "not a file"),
    ("width as text", _replace_opt(_grasp(), "--intrinsics", ["K_width_str.json"]), "whole number"),
    (
        "box outside the image",
        _replace_opt(_grasp(), "--prompt-box", ["150", "100", "300", "200"]),
        "outside",
    ),
    ("empty box", _replace_opt(_grasp(), "--prompt-box", ["100", "80", "60", "40"]), "empty"),
    ("NaN box", _replace_opt(_grasp(), "--prompt-box", ["nan", "0", "10", "10"]), "four numbers"),
    (
        "infinite box",
        _replace_opt(_grasp(), "--prompt-box", ["0", "0", "inf", "10"]),
        "four numbers",
    ),
    (
        "point outside",
        [*_replace_opt(_grasp(), "--prompt-box", []), "--prompt-point", "500", "5"],
        "outside",
    ),
    (
        "NaN point",
        [*_replace_opt(_grasp(), "--prompt-box", []), "--prompt-point", "nan", "5"],
        "two numbers",
    ),
    ("no prompt", _replace_opt(_grasp(), "--prompt-box", []), "no target prompt"),
    (
        "query without grounder",
        [*_replace_opt(_grasp(), "--prompt-box", []), "--query", "the box"],
        "needs a grounding backend",
    ),
    ("query and box", [*_grasp(), "--query", "the box"], "cannot be combined"),
    (
        "empty query",
        [*_replace_opt(_grasp(), "--prompt-box", []), "--query", "", "--grounder", "owlv2"],
        "empty",
    ),
    (
        "unknown grounder",
        [*_replace_opt(_grasp(), "--prompt-box", []), "--query", "x", "--grounder", "nope"],
        "not usable",
    ),
    ("unknown segmenter", [*_grasp(), "--segmenter", "nope"], "unknown segmentation backend"),
    ("unknown planner", [*_grasp(), "--planner", "nope"], "unknown planner backend"),
    ("missing extra planner", [*_grasp(), "--planner", "graspnet"], "pip install"),
    ("--out is a file", _replace_opt(_grasp(), "--out", ["afile"]), "is a file"),
    ("--out below a file", _replace_opt(_grasp(), "--out", ["afile/sub"]), "is a file"),
    (
        "--out not creatable",
        _replace_opt(_grasp(), "--out", ["/proc/graspview-probe/x"]),
        "cannot be written",
    ),
    (
        "--out would overwrite an input",
        [*_replace_opt(_grasp(), "--out", ["."]), "--workspace-mask", "mask.png"],
        "would overwrite the input",
    ),
    ("missing workspace mask", [*_grasp(), "--workspace-mask", "nope.png"], "does not exist"),
    ("empty workspace mask", [*_grasp(), "--workspace-mask", "ws_empty.png"], "empty"),
    ("workspace mask of another size", [*_grasp(), "--workspace-mask", "ws_small.png"], "80x60"),
    ("garbage workspace mask", [*_grasp(), "--workspace-mask", "ws_garbage.png"], "cannot read"),
    ("one colour image, no depth", _grasp("rgb.png", None), "at least two"),
    ("depth with two colour images", [*_grasp(), "--rgb", "rgb_b.png"], "exactly one colour image"),
    ("two views without poses", [*_grasp("rgb.png", None), "--rgb", "rgb_b.png"], "poses"),
    (
        "two views of different sizes",
        [*_grasp("rgb.png", None), "--rgb", "small.png", "--poses", "poses.json"],
        "same camera",
    ),
]:
    setup = (lambda r: shutil.copy(r / "ws.png", r / "mask.png")) if "overwrite" in case else None
    _add("grasp", case, argv, says=says, setup=setup)

# grasp, posed RGB: bad poses files (checked before any reconstruction)
POSED = [*_grasp("rgb.png", None), "--rgb", "rgb_b.png", "--poses"]
for case, name, says in [
    ("missing poses file", "nope.json", "does not exist"),
    ("NaN pose", "poses_nan.json", "NaN"),
    ("non-rigid pose", "poses_nonrigid.json", "not a rigid"),
    ("poses in millimetres", "poses_mm.json", "metres"),
    ("one pose for two images", "poses_one.json", "holds 1 poses"),
    ("poses not JSON", "poses_bad.json", "not valid JSON"),
    ("poses keyed by other names", "poses_keys.json", "no T_base_cam for image"),
    ("poses file holds null", "poses_null.json", "T_base_cam"),
    ("unknown geometry", "poses.json", "unknown geometry backend"),
]:
    extra = ["--geometry", "nope"] if case == "unknown geometry" else []
    _add("grasp", case, [*POSED, name, *extra], says=says)


# grasp, posed RGB with the poses in the wrong order or inverted: sim views of a mango (the issue's
# "best grasp 2 cm below the table") and the real posed shelf views of shared/data
def _posed_setup(source: str, order: list[int], invert: bool = False) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        if source == "apc":
            data = json.loads((APC / "poses.json").read_text())
            names, T = data["images"], [np.asarray(t) for t in data["T_base_cam"]]
            for name in names:
                shutil.copy(APC / "rgb" / name, root / name)
            shutil.copy(APC / "K.json", root / "posedK.json")
        else:
            views = POSED_VIEWS[0]
            names, T = [p.name for p in views["paths"]], list(views["poses"])
            for path in views["paths"]:
                shutil.copy(path, root / path.name)
            shutil.copy(views["dir"] / "K.json", root / "posedK.json")
        poses = [T[i] for i in order]
        if invert:
            poses = [np.linalg.inv(p) for p in poses]
        (root / "posed_poses.json").write_text(json.dumps([p.tolist() for p in poses]))
        (root / "posed_argv.json").write_text(json.dumps(names))

    return setup


POSED_VIEWS: list[dict[str, Any]] = []  # filled by the posed_views fixture when a probe needs it
POSED_ARGV = ["grasp", "--intrinsics", "posedK.json", "--poses", "posed_poses.json", "--out",
              "gout", "--prompt-point", "300", "240", "--rgb", "@posed"]  # fmt: skip
for case, source, order, invert in [
    ("sim posed views, poses of views 1 and 3 swapped", "sim", [2, 1, 0], False),
    ("sim posed views, poses of views 1 and 2 swapped", "sim", [1, 0, 2], False),
    ("sim posed views, T_cam_base given for T_base_cam", "sim", [0, 1, 2], True),
    ("real posed views (10), poses of views 1 and 2 swapped", "apc", [1, 0, *range(2, 10)], False),
    ("real posed views (10), poses in reverse order", "apc", list(range(9, -1, -1)), False),
]:
    setup = _posed_setup(source, order, invert)
    _add("grasp", case, POSED_ARGV, says="do not fit the images", setup=setup, needs=source)


# grasp: a write that fails half-way leaves the old output set as it was; a good write replaces it
def _old_outputs(root: Path) -> None:
    (root / "gout").mkdir()
    for name in ("grasps.json", "grasps_cam.npy", "mask.png", "report.html"):
        (root / "gout" / name).write_text(f"the previous run's {name}")


def _canned_result(monkeypatch: Any, *, fail_report: bool) -> None:
    """The capture run replaced by a fixed result (the writing is what is probed); with
    ``fail_report`` the report writer fails like a full disk, after the other files."""
    from graspview.capture.result import CaptureGraspResult
    from graspview.commands import grasp as gc
    from graspview.grasping.base import GraspSet
    from graspview.perception.base import Mask, Prompts

    def fake_run(capture: Any, **kwargs: Any) -> Any:
        rng = np.random.default_rng(0)
        pts = rng.normal([0, 0, 0.5], 0.05, (200, 3))
        return CaptureGraspResult(
            mode="rgbd", image=capture.images[0], image_path=capture.image_paths[0], K=capture.K,
            T_base_cam=None, prompts=Prompts(boxes=np.array([[60.0, 40, 100, 80]])),
            mask=Mask(np.ones(capture.hw, bool), 1.0, "test"), scene_points_cam=pts,
            scene_colors=np.zeros((200, 3), np.uint8), object_points_cam=pts[:50],
            up_cam=np.array([0.0, -1.0, 0.0]), up_source="table plane",
            grasps_cam=GraspSet.empty("no grasp (canned)"), grasps_base=None,
            reason="no grasp (canned)", n_planned=0, n_colliding=0, scale=1.0,
            scale_source="depth", backends={"planner": "test"}, timings_ms={"total": 1.0},
        )  # fmt: skip

    monkeypatch.setattr(gc, "grasp_from_capture", fake_run)
    if fail_report:
        import graspview.capture.report as report

        def full_disk(*args: Any, **kwargs: Any) -> Any:
            raise OSError(28, "No space left on device", str(args[-1]))

        monkeypatch.setattr(report, "write_report", full_disk)


_add("grasp", "writing fails half-way (full disk)", _grasp(), 2, "No space left",
     setup=_old_outputs, patch=lambda mp: _canned_result(mp, fail_report=True))  # fmt: skip
GRASP_SET = tuple(f"gout/{n}" for n in ("grasps.json", "grasps_cam.npy", "mask.png", "report.html"))
_add("grasp", "writing succeeds: the whole set replaced", _grasp(), 1, "no grasp",
     setup=_old_outputs, patch=lambda mp: _canned_result(mp, fail_report=False),
     writes=GRASP_SET)  # fmt: skip

# replay: a damaged recording is refused before anything runs; the recording is never written
REPLAY = ["replay", "rec", "--out", "rout", "--quiet"]
for case, setup, says in [
    ("no recording folder", _remove("rec"), "no recording folder"),
    ("recording is a file", _chain(_remove("rec"), _write("rec", "x")), "no recording folder"),
    ("empty folder", _chain(_remove("rec"), lambda r: (r / "rec").mkdir()), "missing"),
    ("manifest missing", _remove("rec/manifest.json"), "missing"),
    (
        "manifest truncated",
        _write("rec/manifest.json", '{"schema": "graspview.rec'),
        "not valid JSON",
    ),
    ("manifest is a list", _write("rec/manifest.json", "[1, 2]"), "not a graspview recording"),
    (
        "another schema",
        _edit_json("rec/manifest.json", lambda m: {**m, "schema": "other"}),
        "not a graspview recording",
    ),
    (
        "schema version 99",
        _edit_json("rec/manifest.json", lambda m: {**m, "schema_version": 99}),
        "version",
    ),
    ("calls.jsonl missing", _remove("rec/calls.jsonl"), "missing"),
    ("calls.jsonl garbage line", _write("rec/calls.jsonl", "{not json\n"), "not valid JSON"),
    ("call record without kind", _write("rec/calls.jsonl", '{"x": 1}\n'), "not a call record"),
    (
        "capture indices with a gap",
        _write("rec/calls.jsonl", '{"kind": "robot", "method": "capture", "view": 3}\n'),
        "not 0..n-1",
    ),
    (
        "capture index not a number",
        _write("rec/calls.jsonl", '{"kind": "robot", "method": "capture", "view": [1]}\n'),
        "malformed",
    ),
    ("view image deleted", _remove("rec/views/001.png"), "missing"),
    (
        "view image truncated",
        lambda r: (r / "rec/views/001.png").write_bytes(
            (r / "rec/views/001.png").read_bytes()[:80]
        ),
        "not a readable PNG",
    ),
    (
        "view image replaced (checksum)",
        lambda r: shutil.copy(r / "rgb.png", r / "rec/views/001.png"),
        "checksum",
    ),
    ("view record deleted", _remove("rec/views/001.json"), "missing"),
    ("view record not an object", _write("rec/views/000.json", "[]"), "not a view record"),
    (
        "view record without K",
        _edit_json("rec/views/000.json", lambda v: {k: x for k, x in v.items() if k != "K"}),
        "lacks 'K'",
    ),
    (
        "view K not numeric",
        _edit_json("rec/views/000.json", lambda v: {**v, "K": "K"}),
        "malformed",
    ),
    (
        "arrays truncated",
        lambda r: (r / "rec/arrays/view_000.npz").write_bytes(b"PK\x03\x04"),
        "not a readable NPZ",
    ),
    ("arrays replaced by text", _write("rec/arrays/mask_000.npz", "text"), "not a readable NPZ"),
    ("final arrays deleted", _remove("rec/arrays/final.npz"), "missing"),
    (
        "no query",
        _edit_json("rec/manifest.json", lambda m: {k: v for k, v in m.items() if k != "query"}),
        "holds no query",
    ),
    (
        "empty query",
        _edit_json("rec/manifest.json", lambda m: {**m, "query": " "}),
        "holds no query",
    ),
    (
        "query not text",
        _edit_json("rec/manifest.json", lambda m: {**m, "query": 123}),
        "holds no query",
    ),
    (
        "no robot description",
        _edit_json("rec/manifest.json", lambda m: {k: v for k, v in m.items() if k != "robot"}),
        "robot description",
    ),
    (
        "robot K malformed",
        _edit_json("rec/manifest.json", lambda m: {**m, "robot": {**m["robot"], "K": [1, 2]}}),
        "malformed",
    ),
    (
        "robot pose null",
        _edit_json(
            "rec/manifest.json",
            lambda m: {
                **m,
                "robot": {**m["robot"], "initial": {**m["robot"]["initial"], "T_base_cam": None}},
            },
        ),
        "malformed",
    ),
    (
        "config missing",
        _edit_json("rec/manifest.json", lambda m: {k: v for k, v in m.items() if k != "config"}),
        "PipelineConfig",
    ),
    (
        "config of another class",
        _edit_json(
            "rec/manifest.json",
            lambda m: {
                **m,
                "config": {"__dataclass__": "graspview.perception.base:ScoreWeights", "fields": {}},
            },
        ),
        "PipelineConfig",
    ),
    (
        "config fields not an object",
        _edit_json(
            "rec/manifest.json", lambda m: {**m, "config": {"__dataclass__": "x:y", "fields": 3}}
        ),
        "malformed",
    ),
    ("finished but result missing", _remove("rec/result.json"), "result.json is missing"),
    ("result truncated", _write("rec/result.json", '{"status": '), "not valid JSON"),
]:
    _add("replay", case, REPLAY, says=says, setup=setup)
for case, argv, says in [
    ("--out is the recording", ["replay", "rec", "--out", "rec"], "is the recording"),
    ("--out inside the recording", ["replay", "rec", "--out", "rec/views"], "inside the recording"),
    ("--out is a file", ["replay", "rec", "--out", "afile"], "is a file"),
    ("unknown scorer", [*REPLAY, "--scorer", "nope"], "unknown scorer backend"),
    ("unknown planner", [*REPLAY, "--planner", "nope"], "unknown planner backend"),
    ("no model outputs to serve", [*REPLAY, "--geometry", "recorded"], "model outputs"),
]:
    setup = (
        _edit_json("rec/manifest.json", lambda m: {**m, "model_outputs": False})
        if "model outputs" in case
        else None
    )
    _add("replay", case, argv if "--quiet" in argv else [*argv, "--quiet"], says=says, setup=setup)

# calibrate
CAL = ["calibrate", "--out", "cout"]
for case, extra, says, setup in [
    ("no source of views", [], "exactly one of", None),
    ("--sim and --from", ["--sim", "--from", "views"], "only one of", None),
    ("--sim and --cell", ["--sim", "--cell", "cell.toml"], "exactly one of", None),
    ("--views 2", ["--sim", "--views", "2"], "--views must be >= 3", None),
    ("--from missing folder", ["--from", "nope"], "is not a folder", None),
    ("--from a file", ["--from", "afile"], "is not a folder", None),
    ("board.json garbage", ["--from", "views"], "not valid JSON", _write("views/board.json", "{")),
    (
        "board.json squares as text",
        ["--from", "views"],
        "integers",
        _edit_json("views/board.json", lambda b: {**b, "squares_x": "7"}),
    ),
    (
        "board in millimetres",
        ["--from", "views"],
        "metres",
        _edit_json("views/board.json", lambda b: {**b, "square_length_m": 40}),
    ),
    (
        "board.json unknown dictionary",
        ["--from", "views"],
        "DICT",
        _edit_json("views/board.json", lambda b: {**b, "dictionary": "DICT_NOPE"}),
    ),
    (
        "intrinsics.json missing",
        ["--from", "views"],
        "file not found",
        _remove("views/intrinsics.json"),
    ),
    (
        "intrinsics NaN",
        ["--from", "views"],
        "NaN",
        _edit_json(
            "views/intrinsics.json",
            lambda i: {**i, "K": [[float("nan"), 0, 8], [0, 50, 6], [0, 0, 1]]},
        ),
    ),
    ("poses.json missing", ["--from", "views"], "file not found", _remove("views/poses.json")),
    (
        "poses count mismatch",
        ["--from", "views"],
        "one per image",
        _edit_json("views/poses.json", lambda p: {**p, "T_base_ee": p["T_base_ee"][:1]}),
    ),
    (
        "non-rigid flange pose",
        ["--from", "views"],
        "not a rigid",
        _edit_json(
            "views/poses.json",
            lambda p: {
                **p,
                "T_base_ee": [[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]]
                * len(p["images"]),
            },
        ),
    ),
    ("--board missing file", ["--sim", "--board", "nope.json"], "file not found", None),
    ("--board garbage", ["--sim", "--board", "afile"], "not valid JSON", None),
    ("--out is a file", ["--from", "views", "--out", "afile"], "is a file", None),
    ("--cell invalid", ["--from", "views", "--cell", "afile"], "afile", None),
    ("--min-views -1", ["--sim", "--min-views", "-1"], "min_views", None),
    ("--max-spread nan", ["--sim", "--max-spread", "nan"], "spread", None),
    ("--time-budget 0", ["--sim", "--time-budget", "0"], "time", None),
    ("--time-budget -5", ["--sim", "--time-budget", "-5"], "time", None),
    (
        "--out over the input images",
        ["--from", "views", "--out", "views"],
        "would overwrite the input",
        _edit_json(
            "views/poses.json",
            lambda p: {**p, "images": [f"views/{i}.png" for i in range(len(p["images"]))]},
        ),
    ),
]:
    argv = [*CAL, *extra] if "--out" not in extra else ["calibrate", *extra]
    _add("calibrate", case, argv, says=says, setup=setup)
_add("calibrate", "views with no board: the gate refuses", [*CAL, "--from", "views"], 1, "rejected",
     writes=("cout",))  # fmt: skip

# real: every check before the arm is touched
REAL = ["real", "the mango", "--cell", "cell.toml", "--out", "rout", "--quiet"]
for case, extra, says, setup in [
    ("cell file missing", ["--cell", "nope.toml"], "cannot be read", None),
    ("cell file garbage", ["--cell", "garbage.png"], "not UTF-8", None),
    (
        "address with a shell command",
        [],
        "neither an IP address nor a host name",
        _write("cell.toml", _cell(**{"robot.address": '"999.1.1.1; rm -rf /"'})),
    ),
    (
        "100 m workspace box",
        [],
        "units",
        _write(
            "cell.toml",
            _cell(
                **{
                    "workspace.tcp_lower": "[-50.0, -50.0, 0.0]",
                    "workspace.tcp_upper": "[50.0, 50.0, 50.0]",
                }
            ),
        ),
    ),
    (
        "workspace out of reach",
        [],
        "no pose in it can be reached",
        _write(
            "cell.toml",
            _cell(
                **{
                    "workspace.tcp_lower": "[3.0, 3.0, 0.0]",
                    "workspace.tcp_upper": "[3.5, 3.5, 0.5]",
                }
            ),
        ),
    ),
    (
        "simulator-only grounding",
        ["--grounding", "oracle", "--geometry", "mvs", "--segmentation", "grabcut"],
        "simulator-only",
        None,
    ),
    ("simulator-only geometry", ["--geometry", "emulated"], "simulator-only", None),
    ("--mode rgbd", ["--mode", "rgbd"], "Invalid value", None),
    ("--nbv -1", ["--nbv", "-1"], "nbv", None),
    ("--scale foo", ["--scale", "foo"], "scale", None),
    ("unknown geometry", ["--geometry", "nope"], "unknown geometry backend", None),
    ("unknown planner", ["--planner", "nope"], "unknown planner backend", None),
    ("--out is a file", ["--out", "afile"], "is a file", None),
    ("a backend without its extra", ["--geometry", "vggt"], "pip install", None),
]:
    _add("real", case, [*REAL, *extra], says=says, setup=setup)

# cell check
NOT_RIGID = str([[2.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]])
CELLS = {
    "address with a shell command": (
        {"robot.address": '"999.1.1.1; rm -rf /"'},
        "neither an IP address nor a host name",
    ),
    "address 999.1.1.1": ({"robot.address": '"999.1.1.1"'}, "not a valid IPv4"),
    "empty address": ({"robot.address": '""'}, "must not be empty"),
    "address with spaces": (
        {"robot.address": '"my robot"'},
        "neither an IP address nor a host name",
    ),
    "address label starting with -": ({"robot.address": '"-arm.local"'}, "host name"),
    "address 300 characters": ({"robot.address": '"' + "a" * 300 + '"'}, "host name"),
    "port 0": ({"robot.port": "0"}, "robot.port"),
    "port 70000": ({"robot.port": "70000"}, "robot.port"),
    "port as text": ({"robot.port": '"x"'}, "robot.port"),
    "100 m workspace box": (
        {"workspace.tcp_lower": "[-50.0, -50.0, 0.0]", "workspace.tcp_upper": "[50.0, 50.0, 50.0]"},
        "units",
    ),
    "workspace out of reach": (
        {"workspace.tcp_lower": "[3.0, 3.0, 0.0]", "workspace.tcp_upper": "[3.5, 3.5, 0.5]"},
        "no pose in it can be reached",
    ),
    "camera box out of reach": (
        {"workspace.camera_lower": "[4.0, 4.0, 0.1]", "workspace.camera_upper": "[4.5, 4.5, 0.5]"},
        "camera box",
    ),
    "box upper below lower": ({"workspace.tcp_upper": "[0.0, -0.8, -0.1]"}, "above"),
    "NaN in the box": ({"workspace.tcp_lower": "[nan, -0.7, 0.0]"}, "finite"),
    "box below the table": ({"workspace.table_z": "0.5"}, "below the table"),
    "T_ee_cam not rigid": ({"T_ee_cam.matrix": NOT_RIGID}, "T_ee_cam"),
    "T_ee_cam 3x3": (
        {"T_ee_cam.matrix": "[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]"},
        "4x4",
    ),
    "schema version 2": ({"schema_version": "2"}, "schema_version"),
    "joint speed negative": ({"limits.joint_speed_deg_s": "-20.0"}, "joint_speed_deg_s"),
    "line speed above its limit": ({"limits.linear_speed_m_s": "0.5"}, "linear_speed_m_s"),
    "camera kind unknown": ({"camera.kind": '"webcam"'}, "camera.kind"),
    "camera width 0": ({"camera.width": "0"}, "camera.width"),
    "gripper 5 m wide": ({"gripper.max_width_m": "5.0"}, "max_width_m"),
    "negative TCP offset": ({"gripper.tcp_offset_m": "-1.0"}, "tcp_offset_m"),
    "timeout NaN": ({"robot.action_timeout_s": "nan"}, "action_timeout_s"),
}
for case, (edits, says) in CELLS.items():
    _add(
        "cell check",
        case,
        ["cell", "check", "cell.toml"],
        says=says,
        setup=_write("cell.toml", _cell(**edits)),
    )
for case, text, says in [
    ("missing [robot]", EXAMPLE_CELL.read_text().replace("[robot]", "[robbot]"), "is required"),
    ("unknown key", EXAMPLE_CELL.read_text().replace("[camera]", "[camera]\nzoom = 2"), "zoom"),
    (
        "password and password_env",
        _cell(**{"robot.username": '"admin"\npassword = "x"'}),
        "not both",
    ),
    ("not TOML", "[robot\naddress = ", "not valid TOML"),
    ("empty file", "", "robot"),
    ("binary noise", "\x00\x01\x02\udcff", "cell"),
]:
    data = text.encode("utf-8", "surrogateescape")
    _add(
        "cell check",
        case,
        ["cell", "check", "cell.toml"],
        says=says,
        setup=_write("cell.toml", data),
    )
for case, argv, says in [
    ("missing file", ["cell", "check", "nope.toml"], "cannot be read"),
    ("a folder", ["cell", "check", "views"], "cannot be read"),
    ("an image", ["cell", "check", "rgb.png"], "not UTF-8"),
]:
    _add("cell check", case, argv, says=says)
_add("cell check", "the example cell", ["cell", "check", "cell.toml"], 0, "valid")
_add("cell check", "a host name address", ["cell", "check", "cell.toml"], 0, "kinova-arm.local",
     setup=_write("cell.toml", _cell(**{"robot.address": '"kinova-arm.local"'})))  # fmt: skip
_add("cell check", "an IPv6 address", ["cell", "check", "cell.toml"], 0, "fe80::1",
     setup=_write("cell.toml", _cell(**{"robot.address": '"fe80::1"'})))  # fmt: skip


# bench: arguments, resume mismatch, a folder another run holds
def _foreign_row(root: Path) -> None:
    from dataclasses import asdict

    from graspview.bench import protocols as P

    task = P.tasks("alignment", 1)[0]
    options = {**asdict(task.options), "seed": 999}
    (root / "bout").mkdir()
    row = {"key": task.key, "options": options, "result": {"status": "success"}}
    (root / "bout" / "episodes.jsonl").write_text(json.dumps(row) + "\n")


BENCH = ["bench", "alignment", "--out", "bout"]
for case, extra, says, setup in [
    ("--trials 0", ["--trials", "0"], "--trials", None),
    ("--trials -1", ["--trials", "-1"], "--trials", None),
    ("--trials 100000", ["--trials", "100000"], "--trials", None),
    ("--workers -1", ["--workers", "-1"], "--workers", None),
    ("--workers abc", ["--workers", "abc"], "Invalid value", None),
    ("--engine foo", ["--engine", "foo"], "--engine", None),
    ("--seed -1", ["--seed", "-1"], "--seed", None),
    ("vlm server without model", ["--vlm-base-url", "http://localhost:1"], "both", None),
    ("--out is a file", ["--out", "afile"], "is a file", None),
    ("ray engine without the extra", ["--engine", "ray"], r"graspview\[ray\]", None),
    ("resume with other options", [], "different options", _foreign_row),
]:
    _add("bench", case, [*BENCH, *extra], says=says, setup=setup,
         writes=("bout/.graspview.lock",) if setup else ())  # fmt: skip
_add("bench", "all --trials 0", ["bench", "all", "--trials", "0", "--out", "bout"], says="--trials")
for case, argv, says in [
    ("physics --trials -1", ["bench", "physics", "--trials", "-1"], "Invalid value"),
    (
        "planner with nothing to run",
        ["bench", "planner", "--trials", "0", "--clutter-trials", "0"],
        "nothing to run",
    ),
    (
        "perception-quality --n-nbv 0",
        ["bench", "perception-quality", "--n-nbv", "0"],
        "Invalid value",
    ),
    ("mvs-quality --width 1", ["bench", "mvs-quality", "--width", "1"], "Invalid value"),
    ("mvs-quality --scenes 0", ["bench", "mvs-quality", "--scenes", "0"], "Invalid value"),
    ("perf --repeats 0", ["perf", "--repeats", "0"], "Invalid value"),
    ("unknown command", ["benchmark"], "No such command"),
]:
    _add("bench" if argv[0] == "bench" else "other", case, argv, says=says)
_add("bench", "folder held by another run", BENCH, 2, r"in use by another benchmark run \(pid \d+")
for case, argv, says in [
    ("clear --objects 0", ["bench", "clear", "--objects", "0"], "at least 1 object"),
    ("clear --methods foo", ["bench", "clear", "--methods", "foo"], "unknown method 'foo'"),
    ("clear --planners nope", ["bench", "clear", "--planners", "nope"], "unknown planner"),
    ("clear --layout heap", ["bench", "clear", "--layout", "heap"], "Invalid value"),
    ("clear --trials 0", ["bench", "clear", "--trials", "0"], "trials must be >= 1"),
    ("clear --out is a file", ["bench", "clear", "--out", "afile"], "is a file"),
]:
    _add("bench", case, argv if "--out" in argv else [*argv, "--out", "bout"], says=says)
for case, argv, says in [
    ("mvs-quality --data missing", ["bench", "mvs-quality", "--data", "nodir"], "posed views"),
    ("mvs-quality --data a file", ["bench", "mvs-quality", "--data", "afile"], "posed views"),
    ("segment-quality --data missing", ["bench", "segment-quality", "--data", "nodir"], "posed"),
    ("segment-quality --scenes 0", ["bench", "segment-quality", "--scenes", "0"], "--scenes"),
]:
    _add("bench", case, argv, says=says)

# clear: every option checked before anything runs or is created
CLEAR = ["clear", "--out", "cout", "--quiet"]
for case, extra, says in [
    ("query names nothing", ["--query", "the spaceship"], "names no object"),
    ("empty query", ["--query", ""], "it is empty"),
    ("blank query", ["--query", "   "], "it is empty"),
    ("--objects 0", ["--objects", "0"], "at least 1 object"),
    ("--objects -3", ["--objects", "-3"], "at least 1 object"),
    ("--objects abc", ["--objects", "abc"], "Invalid value"),
    ("--layout heap", ["--layout", "heap"], "Invalid value"),
    ("--rounds 0", ["--rounds", "0"], "rounds"),
    ("--policy foo", ["--policy", "foo"], "policy"),
    ("a prompted segmenter", ["--segmentation", "grabcut"], "oracle"),
    ("unknown geometry", ["--geometry", "nope"], "unknown geometry backend"),
]:
    _add("clear", case, CLEAR + extra, says=says)
for case, argv, says in [
    ("--out is a file", ["clear", "--out", "afile", "--quiet"], "is a file"),
    ("--out below a file", ["clear", "--out", "afile/sub", "--quiet"], "is a file"),
]:
    _add("clear", case, argv, says=says)

_add("other", "backends --json", ["backends", "--json"], 0, "stage")


# --- running a probe ------------------------------------------------------------------------
def _hold_lock(folder: Path) -> subprocess.Popen[bytes]:
    """Another process holding ``folder``'s benchmark lock (as a running benchmark would)."""
    code = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from graspview.bench.runner import locked_output\n"
        "with locked_output(Path(sys.argv[1])):\n"
        "    print('held', flush=True)\n"
        "    time.sleep(120)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, env=env
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"held"
    return proc


@pytest.mark.parametrize("probe", PROBES, ids=[f"{p.command}: {p.case}" for p in PROBES])
def test_probe(probe: Probe, sandbox_base: Path, tmp_path: Path, monkeypatch, request) -> None:
    if probe.needs == "apc" and not (APC / "poses.json").exists():
        pytest.skip(f"real posed views not found at {APC}")
    if probe.needs == "sim" and not POSED_VIEWS:
        POSED_VIEWS.append(request.getfixturevalue("posed_views"))
    root = tmp_path / "sandbox"
    shutil.copytree(sandbox_base, root)
    if probe.setup is not None:
        probe.setup(root)
    argv = list(probe.argv)
    if "@posed" in argv:  # the posed images, in the order of the views
        i = argv.index("@posed")
        names = json.loads((root / "posed_argv.json").read_text())
        argv[i - 1 : i + 1] = [x for name in names for x in ("--rgb", name)]
    monkeypatch.chdir(root)
    monkeypatch.setenv("GRASPVIEW_LOG_DIR", str(tmp_path / "logs"))
    monkeypatch.setenv("COLUMNS", "200")
    if probe.patch is not None:
        probe.patch(monkeypatch)
    holder = _hold_lock(root / "bout") if probe.case == "folder held by another run" else None
    before = _snapshot(root)
    try:
        result = CliRunner().invoke(app, argv)
    finally:
        if holder is not None:
            holder.kill()
            holder.wait()
    after = _snapshot(root)
    output = result.output
    escaped = result.exception is not None and not isinstance(result.exception, SystemExit)
    traceback = "Traceback (most recent call last)" in output or escaped
    allowed = [w for w in probe.writes]
    if holder is not None:
        allowed.append("bout/.graspview.lock")

    def may_write(path: str) -> bool:
        return any(path == w or path.startswith(w + "/") for w in allowed)

    changed = [p for p in before if p in after and before[p] != after[p] and not may_write(p)]
    removed = [p for p in before if p not in after]
    created = [p for p in after if p not in before and not may_write(p)]
    staging = [p for p in after if STAGING in p]
    ROWS.append(
        {
            "command": probe.command,
            "code": result.exit_code,
            "expected": probe.code,
            "traceback": traceback,
            "wrong_ok": result.exit_code == 0 and probe.code != 0,
            "files": bool(changed or removed or created or staging),
            "motion": False,
        }
    )
    assert not traceback, output
    assert result.exit_code == probe.code, output
    if probe.says:
        assert re.search(probe.says, " ".join(output.split())), output
    assert not staging, staging
    assert not changed and not removed, (changed, removed)
    assert not created, created
    if probe.case == "writing succeeds: the whole set replaced":
        assert "previous run" not in (root / "gout" / "grasps.json").read_text()


# --- episodes with one faulty backend ------------------------------------------------------------
def _fault_episode(fault: str) -> tuple[Any, Any]:
    from graspview.grasping.base import GraspSet
    from graspview.perception.base import Mask, ViewScore
    from graspview.pipeline import GraspView, NBVConfig, PipelineConfig
    from hostile_world import (
        BoxGrounder,
        BoxReconstructor,
        BoxSegmenter,
        BoxWorldRobot,
        FixedScorer,
        TopDownPlanner,
    )

    robot = BoxWorldRobot(nan_pose=fault == "robot reports a NaN camera pose")
    grounder, segmenter = BoxGrounder(robot), BoxSegmenter(robot)
    reconstructor, scorer, planner = BoxReconstructor(), FixedScorer(), TopDownPlanner()

    def scores(value: Callable[[Any], Any]) -> Any:
        class Faulty(FixedScorer):
            def score(self, views: Any, context: Any) -> Any:
                return value(views)

        return Faulty()

    nan = float("nan")
    if fault == "scorer returns NaN scores":
        scorer = scores(lambda views: [ViewScore(nan, nan, nan) for _ in views])
    elif fault == "scorer returns infinite scores":
        scorer = scores(lambda views: [ViewScore(float("inf"), 0.5, 0.1) for _ in views])
    elif fault == "scorer returns one score too few":
        scorer = scores(lambda views: [ViewScore(0.5, 0.5, 0.1) for _ in views][1:])
    elif fault == "scorer returns None":
        scorer = scores(lambda views: None)
    elif fault == "scorer returns strings":
        scorer = scores(lambda views: ["good"] * len(views))
    elif fault == "scorer raises":
        scorer = scores(lambda views: 1 / 0)
    elif fault.startswith("reconstructor"):

        class FaultyGeometry(BoxReconstructor):
            def reconstruct(self, images: Any, hints: Any = None) -> Any:
                from dataclasses import replace

                recon = super().reconstruct(images, hints)
                if fault == "reconstructor returns NaN points":
                    return replace(recon, points_model=np.full_like(recon.points_model, np.nan))
                if fault == "reconstructor returns the wrong shapes":
                    return replace(recon, depth=recon.depth[:, :10])
                raise RuntimeError("CUDA error: device-side assert triggered")

        reconstructor = FaultyGeometry()
    elif fault == "segmenter returns a 10x10 mask":

        class Tiny(BoxSegmenter):
            def segment(self, image: Any, prompts: Any) -> Mask:
                return Mask(np.ones((10, 10), bool), 1.0)

        segmenter = Tiny(robot)
    elif fault == "segmenter returns a uint8 mask":

        class Bytes(BoxSegmenter):
            def segment(self, image: Any, prompts: Any) -> Mask:
                return Mask(super().segment(image, prompts).mask.astype(np.uint8), 1.0)

        segmenter = Bytes(robot)
    elif fault == "segmenter raises":

        class Raising(BoxSegmenter):
            def segment(self, image: Any, prompts: Any) -> Mask:
                raise MemoryError("out of memory")

        segmenter = Raising(robot)
    elif fault == "grounder raises":

        class RaisingGrounder(BoxGrounder):
            def ground(self, image: Any, query: str) -> Any:
                raise KeyError("model output")

        grounder = RaisingGrounder(robot)
    elif fault.startswith("planner"):

        class FaultyPlanner(TopDownPlanner):
            def plan(self, object_points_cam: Any, scene_points_cam: Any, **kw: Any) -> Any:
                if fault == "planner raises":
                    raise RuntimeError("planner crashed")
                if fault == "planner returns NaN grasps":
                    return GraspSet(np.full((2, 17), np.nan))
                if fault == "planner returns a list":
                    return [1, 2, 3]
                return GraspSet.from_arrays(
                    [0.9], [0.07], np.eye(3)[None], [[0, 0, 0.5]], frame="base"
                )

        planner = FaultyPlanner()
    system = GraspView(
        PipelineConfig(mode="mv", nbv=NBVConfig(budget=2)),
        grounder=grounder, segmenter=segmenter, reconstructor=reconstructor, scorer=scorer,
        planner=planner,
    )  # fmt: skip
    return system.run(robot, "the box"), robot


FAULTS = {
    "no fault (control)": "grasp_failed",
    "scorer returns NaN scores": "scoring_failed",
    "scorer returns infinite scores": "scoring_failed",
    "scorer returns one score too few": "scoring_failed",
    "scorer returns None": "scoring_failed",
    "scorer returns strings": "scoring_failed",
    "scorer raises": "scoring_failed",
    "reconstructor returns NaN points": "reconstruction_failed",
    "reconstructor returns the wrong shapes": "reconstruction_failed",
    "reconstructor raises": "reconstruction_failed",
    "segmenter returns a 10x10 mask": "segmentation_failed",
    "segmenter returns a uint8 mask": "segmentation_failed",
    "segmenter raises": "segmentation_failed",
    "grounder raises": "segmentation_failed",
    "planner raises": "planning_failed",
    "planner returns NaN grasps": "planning_failed",
    "planner returns a list": "planning_failed",
    "planner returns grasps in the base frame": "planning_failed",
    "robot reports a NaN camera pose": "invalid_input",
}


def _motions_to_rejected(result: Any, robot: Any) -> int:
    """Commanded camera poses equal to a candidate the episode's feasibility check rejected, or
    refused by the robot's own check."""
    rejected = [
        np.asarray(c.T_base_cam)
        for step in result.nbv_steps
        for c in step.candidates
        if not c.feasible
    ]
    hits = [T for T in robot.motions if any(np.allclose(T, R, atol=1e-9) for R in rejected)]
    return len(hits) + len(robot.rejected_motions())


@pytest.mark.parametrize("fault", list(FAULTS))
def test_episode_fault(fault: str) -> None:
    result, robot = _fault_episode(fault)
    moved_wrong = _motions_to_rejected(result, robot)
    ROWS.append(
        {
            "command": "episode (Python API)",
            "code": result.status.value,
            "expected": FAULTS[fault],
            "traceback": False,
            "wrong_ok": result.success and FAULTS[fault] != "success",
            "files": False,
            "motion": moved_wrong > 0,
        }
    )
    assert result.status.value == FAULTS[fault], result.reason
    assert moved_wrong == 0
    if fault != "no fault (control)":
        assert result.attempts == (), "no grasp may be tried after a fault"


def test_the_motion_guard_refuses_an_index_the_feasibility_mask_rejected() -> None:
    """The last check before a camera motion: an index the feasibility mask rejected, a
    non-finite score or an index out of range never becomes a motion command."""
    from graspview.episode import EpisodeStatus
    from graspview.pipeline import EpisodeFailure, checked_view_target

    poses = np.stack([np.eye(4)] * 3)
    feasible = np.array([False, True, True])
    scores = np.array([0.9, 0.5, np.nan])
    assert np.array_equal(checked_view_target(poses, feasible, scores, 1), np.eye(4))
    for index, status in ((0, EpisodeStatus.ERROR), (2, EpisodeStatus.SCORING_FAILED),
                          (7, EpisodeStatus.ERROR), (-1, EpisodeStatus.ERROR)):  # fmt: skip
        with pytest.raises(EpisodeFailure, match="no motion") as info:
            checked_view_target(poses, feasible, scores, index)
        assert info.value.status is status


def test_every_nbv_motion_goes_through_the_guard(monkeypatch) -> None:
    """Every camera motion of the NBV loop is a pose the guard returned (it is on the path)."""
    import graspview.pipeline.episode as episode

    guarded: list[Any] = []
    real = episode.checked_view_target

    def spy(*args: Any) -> Any:
        guarded.append(real(*args))
        return guarded[-1]

    monkeypatch.setattr(episode, "checked_view_target", spy)
    result, robot = _fault_episode("no fault (control)")
    chosen = [
        np.asarray(step.candidates[step.chosen].T_base_cam)
        for step in result.nbv_steps
        if step.chosen is not None
    ]
    assert result.nbv_count == 2 and len(guarded) == len(chosen) == 2
    assert all(np.allclose(g, c) for g, c in zip(guarded, chosen))
    assert all(any(np.array_equal(g, m) for m in robot.motions) for g in guarded)
    ROWS.append({"command": "episode (Python API)", "code": result.status.value,
                 "expected": "grasp_failed", "traceback": False, "wrong_ok": False,
                 "files": False, "motion": _motions_to_rejected(result, robot) > 0})  # fmt: skip


# --- the table ----------------------------------------------------------------------------------
def probe_table(rows: list[dict[str, Any]]) -> str:
    order = ["demo", "scene", "grasp", "replay", "calibrate", "real", "cell check", "clear",
             "bench", "other", "episode (Python API)"]  # fmt: skip

    lines = [
        "| command | probes | tracebacks | wrong answers with exit 0 | files overwritten, "
        "half-written or left behind | motions to rejected views | outcomes |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    total = {"n": 0, "tb": 0, "wrong": 0, "files": 0, "motion": 0}
    for command in order:
        group = [r for r in rows if r["command"] == command]
        if not group:
            continue
        from collections import Counter

        outcomes = Counter(str(r["code"]) for r in group)
        label = "exit " if command != "episode (Python API)" else ""
        text = ", ".join(f"{label}{k}: {v}" for k, v in sorted(outcomes.items()))
        counts = {
            "n": len(group),
            "tb": sum(r["traceback"] for r in group),
            "wrong": sum(r["wrong_ok"] for r in group),
            "files": sum(r["files"] for r in group),
            "motion": sum(r["motion"] for r in group),
        }
        for k in total:
            total[k] += counts[k]
        lines.append(
            f"| {command} | {counts['n']} | {counts['tb']} | {counts['wrong']} | "
            f"{counts['files']} | {counts['motion']} | {text} |"
        )
    lines.append(
        f"| **all** | **{total['n']}** | **{total['tb']}** | **{total['wrong']}** | "
        f"**{total['files']}** | **{total['motion']}** | |"
    )
    return "\n".join(lines)


def test_probe_table_in_readme() -> None:
    expected = len(PROBES) + len(FAULTS) + 1  # + the guard-on-the-path episode
    skipped = sum(1 for p in PROBES if p.needs == "apc") if not (APC / "poses.json").exists() else 0
    skipped += sum(1 for p in PROBES if p.needs == "sim") if not POSED_VIEWS else 0
    if len(ROWS) < expected - skipped or skipped:
        pytest.skip(f"the table needs every probe: {len(ROWS)} of {expected} ran")
    table = probe_table(ROWS)
    text = README.read_text()
    start, end = text.index(TABLE_START), text.index(TABLE_END)
    current = text[start + len(TABLE_START) : end].strip()
    if os.environ.get("GRASPVIEW_UPDATE_PROBE_TABLE") == "1":
        README.write_text(text[: start + len(TABLE_START)] + "\n" + table + "\n" + text[end:])
        return
    assert current == table, f"README probe table is out of date; measured:\n{table}"
