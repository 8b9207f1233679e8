"""Property-based fuzzing of every public loader (issue 17): hostile files end in the loader's own
typed error (naming the file) or load; never another exception.

Loaders: colour images, depth (PNG and .npy), intrinsics (JSON and .mat), poses, workspace masks
(graspview.capture.io), cell files (graspview.cell), recordings (graspview.recording: open, verify
every file, the recorded config and the replay robot), calibration views folders
(graspview.calibration.folder). The default suite runs ``FAST`` examples per loader; the ``slow``
run (``pytest -m slow tests/test_fuzz_loaders.py``) runs ``FULL`` = 1000 each.
"""

from __future__ import annotations

import io
import json
import shutil
import struct
import tempfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from graspview.calibration.folder import CalibrationInputError
from graspview.capture.io import (
    CaptureInputError,
    load_depth,
    load_intrinsics,
    load_poses,
    load_rgb,
    load_workspace_mask,
)
from graspview.cell import CellConfigError, load_cell
from graspview.recording.format import RecordingError

FAST = 150
FULL = 1000
EXAMPLE_CELL = Path(__file__).resolve().parents[1] / "examples" / "cell.example.toml"

SIZES = pytest.mark.parametrize(
    "examples",
    [pytest.param(FAST, id="fast"), pytest.param(FULL, id="full", marks=pytest.mark.slow)],
)


EXAMPLES_RUN: dict[str, int] = {}


def _counted(name: str) -> Callable[[Any], Any]:
    """Count the examples a fuzz body really ran (the figure the issue asks for)."""
    import functools

    def decorate(fn: Callable[..., None]) -> Callable[..., None]:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> None:
            EXAMPLES_RUN[name] = EXAMPLES_RUN.get(name, 0) + 1
            fn(*args, **kwargs)

        return wrapper

    return decorate


def _check_count(name: str, examples: int) -> None:
    assert EXAMPLES_RUN.pop(name, 0) >= examples, f"{name}: fewer than {examples} examples ran"


def _settings(examples: int) -> Callable[[Any], Any]:
    return settings(
        max_examples=examples,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# --- strategies ---------------------------------------------------------------------------------
JSON_SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
)
JSON_VALUES = st.recursive(
    JSON_SCALARS,
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=30,
)
NUMBERS = (
    st.floats(allow_nan=True, allow_infinity=True)
    | st.integers(min_value=-(10**6), max_value=10**6)
    | st.sampled_from([0.0, -1.0, 1e-300, 1e300, 320.0, 240.0, 600.0])
)


def _matrix(rows: int, cols: int) -> st.SearchStrategy[Any]:
    return st.lists(st.lists(NUMBERS, min_size=cols, max_size=cols), min_size=rows, max_size=rows)


def _png_header(width: int, height: int) -> bytes:
    """A PNG that claims ``width`` x ``height`` pixels and holds (almost) no data: a
    decompression bomb as far as its header goes."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 64))
        + chunk(b"IEND", b"")
    )  # fmt: skip


@st.composite
def image_files(draw: st.DrawFn) -> tuple[str, bytes]:
    """(suffix, bytes) of an image file: valid in many modes and formats, truncated, corrupted,
    a decompression bomb header, or noise."""
    kind = draw(st.sampled_from(["valid", "truncated", "flipped", "bomb", "noise", "png-noise"]))
    if kind == "bomb":  # 200 Mpx and more: beyond Pillow's limit of 2 x 89.5 Mpx
        width = draw(st.sampled_from([15000, 20000, 60000, 2**31 - 1]))
        height = draw(st.sampled_from([15000, 20000, 2**31 - 1]))
        return ".png", _png_header(width, height)
    if kind == "noise":
        return draw(st.sampled_from([".png", ".jpg", ".tif", ""])), draw(st.binary(max_size=300))
    if kind == "png-noise":
        return ".png", b"\x89PNG\r\n\x1a\n" + draw(st.binary(max_size=300))
    mode = draw(st.sampled_from(["L", "RGB", "RGBA", "P", "I;16", "I", "F", "1", "LA", "CMYK"]))
    w, h = draw(st.integers(1, 24)), draw(st.integers(1, 24))
    fmt = draw(st.sampled_from(["PNG", "TIFF", "BMP", "JPEG", "GIF"]))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    img = Image.new(mode, (w, h))
    if mode in ("L", "P", "1", "I", "I;16", "F"):  # single-band: random content
        img.putdata([int(v) for v in rng.integers(0, 255, w * h)])
    buf = io.BytesIO()
    try:
        img.save(buf, format=fmt)
    except (OSError, ValueError, KeyError):
        buf = io.BytesIO()
        img.convert("RGB").save(buf, format="PNG")
        fmt = "PNG"
    data = buf.getvalue()
    if kind == "truncated":
        data = data[: draw(st.integers(0, max(0, len(data) - 1)))]
    elif kind == "flipped" and data:
        data = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] = draw(st.integers(0, 255))
        data = bytes(data)
    return {"PNG": ".png", "TIFF": ".tif", "BMP": ".bmp", "JPEG": ".jpg", "GIF": ".gif"}[fmt], data


DTYPES = st.sampled_from(
    [np.bool_, np.int8, np.uint8, np.int16, np.uint16, np.int32, np.int64, np.float16, np.float32,
     np.float64, np.complex64]
)  # fmt: skip


@st.composite
def npy_files(draw: st.DrawFn) -> bytes:
    """Bytes of a .npy file: arrays of many dtypes and shapes (NaN, inf, negative values), object
    arrays (pickles, which must be refused), or noise."""
    kind = draw(st.sampled_from(["array", "array", "object", "noise", "truncated"]))
    if kind == "noise":
        return draw(st.binary(max_size=200))
    if kind == "object":
        buf = io.BytesIO()
        np.save(buf, np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
        return buf.getvalue()
    arr = draw(
        hnp.arrays(
            DTYPES,
            hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=12),
            elements=None,
        )
    )
    buf = io.BytesIO()
    np.save(buf, arr)
    data = buf.getvalue()
    if kind == "truncated":
        data = data[: draw(st.integers(0, max(0, len(data) - 1)))]
    return data


def _write(folder: Path, name: str, data: bytes | str) -> Path:
    path = folder / name
    if isinstance(data, str):
        path.write_text(data)
    else:
        path.write_bytes(data)
    return path


def _expect(fn: Callable[[], Any], *errors: type[BaseException]) -> None:
    try:
        fn()
    except errors:
        pass


# --- the capture loaders ------------------------------------------------------------------------
@SIZES
def test_fuzz_colour_images(examples: int) -> None:
    @_settings(examples)
    @given(image_files())
    @_counted("colour_images")
    def run(file: tuple[str, bytes]) -> None:
        with tempfile.TemporaryDirectory() as d:
            path = _write(Path(d), f"rgb{file[0]}", file[1])
            _expect(lambda: load_rgb(path), CaptureInputError)

    run()
    _check_count("colour_images", examples)


@SIZES
def test_fuzz_depth(examples: int) -> None:
    @_settings(examples)
    @given(
        st.one_of(image_files(), npy_files().map(lambda b: (".npy", b))),
        st.sampled_from([1000.0, 1.0, 0.0, -1.0, float("nan"), float("inf"), 1e-300]),
        st.booleans(),
        st.booleans(),
    )
    @_counted("depth")
    def run(file: tuple[str, bytes], scale: float, with_hw: bool, force: bool) -> None:
        with tempfile.TemporaryDirectory() as d:
            path = _write(Path(d), f"depth{file[0]}", file[1])
            hw = (6, 8) if with_hw else None
            _expect(lambda: load_depth(path, scale, expected_hw=hw, force=force), CaptureInputError)

    run()
    _check_count("depth", examples)


@st.composite
def intrinsics_files(draw: st.DrawFn) -> tuple[str, bytes]:
    kind = draw(st.sampled_from(["json", "json", "anyjson", "mat", "noise"]))
    if kind == "noise":
        return draw(st.sampled_from([".json", ".mat"])), draw(st.binary(max_size=200))
    if kind == "anyjson":
        return ".json", json.dumps(draw(JSON_VALUES)).encode()
    if kind == "mat":
        from scipy.io import savemat

        buf = io.BytesIO()
        value = draw(
            st.one_of(
                hnp.arrays(np.float64, draw(st.sampled_from([(3, 3), (2, 3), (9,), (3, 3, 1)]))),
                st.just(np.array("text")),
            )
        )
        payload = {draw(st.sampled_from(["intrinsic_matrix", "K", "other"])): value}
        if draw(st.booleans()):
            payload["factor_depth"] = draw(
                st.one_of(st.just(np.array([[1000.0]])), hnp.arrays(np.float64, (2,)))
            )
        savemat(buf, payload)
        return ".mat", buf.getvalue()
    keys = draw(
        st.dictionaries(
            st.sampled_from(["K", "fx", "fy", "cx", "cy", "width", "height", "camera_matrix"]),
            st.one_of(_matrix(3, 3), NUMBERS, JSON_VALUES),
            max_size=7,
        )
    )
    return ".json", json.dumps(keys).encode()


@SIZES
def test_fuzz_intrinsics(examples: int) -> None:
    @_settings(examples)
    @given(intrinsics_files(), st.sampled_from([None, (480, 640), (1, 1)]))
    @_counted("intrinsics")
    def run(file: tuple[str, bytes], hw: tuple[int, int] | None) -> None:
        with tempfile.TemporaryDirectory() as d:
            path = _write(Path(d), f"K{file[0]}", file[1])
            _expect(lambda: load_intrinsics(path, hw), CaptureInputError)

    run()
    _check_count("intrinsics", examples)


@st.composite
def poses_files(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["list", "mapping", "rigid", "anyjson", "noise"]))
    if kind == "noise":
        return draw(st.binary(max_size=200))
    if kind == "anyjson":
        return json.dumps(draw(JSON_VALUES)).encode()
    if kind == "rigid":
        t = draw(st.lists(NUMBERS, min_size=3, max_size=3))
        poses = [[[1, 0, 0, t[0]], [0, 1, 0, t[1]], [0, 0, 1, t[2]], [0, 0, 0, 1]]] * draw(
            st.integers(0, 3)
        )
        return json.dumps({"T_base_cam": poses}).encode()
    entries = st.one_of(_matrix(4, 4), JSON_VALUES)
    if kind == "list":
        value: Any = draw(st.lists(entries, max_size=3))
    else:
        value = draw(st.dictionaries(st.sampled_from(["a.png", "a", "b.png", "x"]), entries))
    return json.dumps({"T_base_cam": value} if draw(st.booleans()) else value).encode()


@SIZES
def test_fuzz_poses(examples: int) -> None:
    @_settings(examples)
    @given(poses_files())
    @_counted("poses")
    def run(data: bytes) -> None:
        with tempfile.TemporaryDirectory() as d:
            path = _write(Path(d), "poses.json", data)
            _expect(lambda: load_poses(path, ["a.png", "b.png"]), CaptureInputError)

    run()
    _check_count("poses", examples)


@SIZES
def test_fuzz_workspace_masks(examples: int) -> None:
    @_settings(examples)
    @given(st.one_of(image_files(), npy_files().map(lambda b: (".npy", b))))
    @_counted("workspace_masks")
    def run(file: tuple[str, bytes]) -> None:
        with tempfile.TemporaryDirectory() as d:
            path = _write(Path(d), f"mask{file[0]}", file[1])
            _expect(lambda: load_workspace_mask(path, (6, 8)), CaptureInputError)

    run()
    _check_count("workspace_masks", examples)


# --- cell files ---------------------------------------------------------------------------------
TOML_LITERALS = [
    '""', '"999.1.1.1; rm -rf /"', '"localhost"', "nan", "inf", "-inf", "0", "-1", "1e308",
    "true", "[]", "[1, 2]", '[[1, 2], [3, 4]]', "{}", '{ a = 1 }', "1979-05-27", '"\\u0000"',
    "[nan, nan, nan]", "[1e9, 1e9, 1e9]", "[-100.0, -100.0, -100.0]", "[100.0, 100.0, 100.0]",
]  # fmt: skip


@st.composite
def cell_texts(draw: st.DrawFn) -> str:
    """The example cell with some values replaced (hostile literals, random numbers or strings),
    some lines deleted or duplicated, or noise."""
    lines = EXAMPLE_CELL.read_text().splitlines()
    kind = draw(st.sampled_from(["edit", "edit", "edit", "delete", "noise", "truncate"]))
    if kind == "noise":
        return draw(st.text(max_size=300))
    if kind == "truncate":
        text = EXAMPLE_CELL.read_text()
        return text[: draw(st.integers(0, len(text)))]
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "delete":
            del lines[i]
            continue
        key, sep, _ = lines[i].partition("=")
        if not sep:
            lines.insert(i, draw(st.sampled_from(["[robot]", "[extra]", "x = 1", "[[T_ee_cam]]"])))
            continue
        literal = draw(
            st.one_of(
                st.sampled_from(TOML_LITERALS),
                st.floats(allow_nan=False).map(repr),
                st.integers().map(str),
                st.text(max_size=10).map(json.dumps),
            )
        )
        lines[i] = f"{key}= {literal}"
    return "\n".join(lines) + "\n"


@SIZES
def test_fuzz_cell_files(examples: int) -> None:
    from graspview.robots.safety import SafetyLimits

    @_settings(examples)
    @given(cell_texts())
    @_counted("cell_files")
    def run(text: str) -> None:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "cell.toml"
            path.write_text(text, encoding="utf-8", errors="surrogatepass")

            def load() -> None:
                cfg = load_cell(path)
                SafetyLimits.from_cell(cfg)  # what `cell check` and `real` build from it

            _expect(load, CellConfigError)

    run()
    _check_count("cell_files", examples)


# --- recordings ---------------------------------------------------------------------------------
RECORDING_FILES = [
    "manifest.json", "calls.jsonl", "result.json", "views/000.json", "views/000.png",
    "views/001.json", "views/001.png", "arrays/view_000.npz", "arrays/mask_000.npz",
    "arrays/final.npz",
]  # fmt: skip


def _set_json_value(doc: Any, path: list[Any], value: Any) -> Any:
    """``doc`` with the value at ``path`` (keys/indices, taken modulo what exists) replaced."""
    if not path or not isinstance(doc, (dict, list)) or not doc:
        return value
    if isinstance(doc, dict):
        key = sorted(doc)[hash(str(path[0])) % len(doc)]
        doc[key] = _set_json_value(doc[key], path[1:], value)
    else:
        i = int(path[0]) % len(doc)
        doc[i] = _set_json_value(doc[i], path[1:], value)
    return doc


@st.composite
def recording_damage(draw: st.DrawFn) -> tuple[str, str, Any]:
    name = draw(st.sampled_from(RECORDING_FILES))
    kind = draw(st.sampled_from(["delete", "truncate", "flip", "json", "json", "append"]))
    if kind == "json":
        arg: Any = (draw(st.lists(st.integers(0, 50), max_size=4)), draw(JSON_VALUES))
    elif kind in ("truncate", "flip"):
        arg = draw(st.integers(0, 10**6))
    elif kind == "append":
        arg = draw(st.binary(min_size=1, max_size=50))
    else:
        arg = None
    return name, kind, arg


def _damage(root: Path, damage: tuple[str, str, Any]) -> None:
    name, kind, arg = damage
    path = root / name
    if kind == "delete":
        path.unlink()
        return
    data = path.read_bytes()
    if kind == "truncate":
        path.write_bytes(data[: arg % max(1, len(data))])
    elif kind == "flip":
        if data:
            b = bytearray(data)
            b[arg % len(b)] ^= 0xFF
            path.write_bytes(bytes(b))
    elif kind == "append":
        path.write_bytes(data + arg)
    else:
        where, value = arg
        try:
            if name.endswith(".jsonl"):
                lines = data.decode().splitlines()
                i = where[0] % len(lines) if where else 0
                lines[i] = json.dumps(_set_json_value(json.loads(lines[i]), where[1:], value))
                path.write_text("\n".join(lines) + "\n")
                return
            if name.endswith(".json"):
                path.write_text(json.dumps(_set_json_value(json.loads(data), where, value)))
                return
        except (ValueError, ZeroDivisionError, IndexError):  # damaged before (emptied): replace
            pass
        path.write_text(json.dumps(value))  # a binary (or broken) file becomes JSON text


@SIZES
def test_fuzz_recordings(examples: int, small_recording: Path) -> None:
    from graspview.recording.format import Recording
    from graspview.recording.replay_robot import ReplayRobot

    def load(root: Path) -> None:
        rec = Recording.open(root)
        rec.verify()
        rec.config()
        ReplayRobot(rec, kinematics=False)

    load(small_recording)  # the undamaged recording loads

    @_settings(examples)
    @given(st.lists(recording_damage(), min_size=1, max_size=3))
    @_counted("recordings")
    def run(damages: list[tuple[str, str, Any]]) -> None:
        with tempfile.TemporaryDirectory() as d:
            root = Path(d) / "rec"
            shutil.copytree(small_recording, root)
            for damage in damages:
                if (root / damage[0]).exists():
                    _damage(root, damage)
            _expect(lambda: load(root), RecordingError)

    run()
    _check_count("recordings", examples)


# --- calibration views folders ------------------------------------------------------------------
@SIZES
def test_fuzz_calibration_folders(examples: int, small_views_folder: Path) -> None:
    from graspview.calibration.folder import load_view_folder
    from graspview.calibration.procedure import read_frames

    def load(root: Path) -> None:
        read_frames(load_view_folder(root))

    load(small_views_folder)

    @_settings(examples)
    @given(
        st.sampled_from(["board.json", "intrinsics.json", "poses.json", "images/000.png"]),
        st.sampled_from(["delete", "truncate", "json", "json", "json"]),
        st.lists(st.integers(0, 50), max_size=4),
        JSON_VALUES,
        st.integers(0, 10**6),
    )
    @_counted("calibration_folders")
    def run(name: str, kind: str, where: list[int], value: Any, cut: int) -> None:
        with tempfile.TemporaryDirectory() as d:
            root = Path(d) / "views"
            shutil.copytree(small_views_folder, root)
            arg = cut if kind == "truncate" else (where, value)
            _damage(root, (name, kind, arg))
            _expect(lambda: load(root), CalibrationInputError)

    run()
    _check_count("calibration_folders", examples)
