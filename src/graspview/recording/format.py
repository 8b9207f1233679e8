"""The on-disk episode recording: a folder of PNG, JSON and NPZ files (docs/recording-format.md).

::

    DIR/manifest.json      schema name + version, graspview version, robot, query, scene, config,
                           backend names and labels, whether the episode finished
    DIR/views/NNN.png      the wrist RGB of capture NNN (lossless)
    DIR/views/NNN.json     its pose, intrinsics, timestamp, robot state and array file
    DIR/arrays/*.npz       depth (sensor), simulator truth, model outputs, final clouds
    DIR/calls.jsonl        every robot / model / truth call, in order, one JSON object a line
    DIR/result.json        the episode's EpisodeResult.to_dict()

:class:`RecordingWriter` writes it incrementally (``calls.jsonl`` is flushed per call, so a
crashed real episode still leaves a readable partial recording); :class:`Recording` reads it back
and checks the schema, the files and the image checksums, raising :class:`RecordingError` (or
:class:`RecordingSchemaError` for a version this code does not read) with the file it is about.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import importlib
import json
import math
import os
import time
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError
from graspview.robots.base import GroundTruth, Observation

SCHEMA_NAME = "graspview.recording"
SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
CALLS = "calls.jsonl"
RESULT = "result.json"
VIEWS_DIR = "views"
ARRAYS_DIR = "arrays"


class RecordingError(GraspViewError):
    """A recording folder is missing, incomplete or corrupted; the message names the file."""


class RecordingSchemaError(RecordingError):
    """The recording's schema name or version is not one this version of graspview reads."""


# --- JSON values --------------------------------------------------------------------------------
def to_json_value(value: Any) -> Any:
    """Plain JSON for recordings: arrays -> lists, non-finite floats -> null, enums -> values.

    Dataclass instances become ``{"__dataclass__": "module:Class", "fields": {...}}`` and tuples
    ``{"__tuple__": [...]}`` so :func:`from_json_value` rebuilds configurations exactly; anything
    else that JSON cannot hold becomes ``{"__unserialisable__": repr}``.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        cls = type(value)
        return {
            "__dataclass__": f"{cls.__module__}:{cls.__qualname__}",
            "fields": {
                f.name: to_json_value(getattr(value, f.name)) for f in dataclasses.fields(value)
            },
        }
    if isinstance(value, enum.Enum):
        return to_json_value(value.value)
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return {"__tuple__": [to_json_value(v) for v in value]}
    if isinstance(value, list):
        return [to_json_value(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_json_value(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Path):
        return str(value)
    return {"__unserialisable__": repr(value)}


def plain_json(value: Any) -> Any:
    """Like :func:`to_json_value` but tuples stay lists and dataclasses plain dicts (for logs)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [plain_json(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): plain_json(v) for k, v in value.items()}
    return to_json_value(value)


def is_unserialisable(value: Any) -> bool:
    return isinstance(value, dict) and "__unserialisable__" in value


def from_json_value(value: Any) -> Any:
    """Inverse of :func:`to_json_value` for values it wrote. Only ``graspview`` dataclasses are
    rebuilt (a recording never imports arbitrary modules); others stay tagged dicts."""
    if isinstance(value, list):
        return [from_json_value(v) for v in value]
    if not isinstance(value, dict):
        return value
    if "__tuple__" in value:
        return tuple(from_json_value(v) for v in value["__tuple__"])
    if "__dataclass__" in value:
        module_name, _, qualname = str(value["__dataclass__"]).partition(":")
        fields = {k: from_json_value(v) for k, v in value.get("fields", {}).items()}
        if module_name == "graspview" or module_name.startswith("graspview."):
            try:
                cls: Any = importlib.import_module(module_name)
                for part in qualname.split("."):
                    cls = getattr(cls, part)
                if isinstance(cls, type) and dataclasses.is_dataclass(cls):
                    known = {f.name for f in dataclasses.fields(cls)}
                    factory: Any = cls
                    return factory(**{k: v for k, v in fields.items() if k in known})
            except (ImportError, AttributeError, TypeError, ValueError):
                pass
        return {"__dataclass__": value["__dataclass__"], "fields": fields}
    return {k: from_json_value(v) for k, v in value.items()}


def code_fingerprint() -> str:
    """SHA-256 over graspview's own Python sources (paths and bytes), first 16 hex digits.

    The package version does not change between commits; this does, so a replay can say when
    the code that replays differs from the code that recorded (decisions may differ for that
    reason alone). 10-50 ms (measured).
    """
    import hashlib

    import graspview

    package = Path(graspview.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def image_crc32(image: NDArray[Any]) -> int:
    """CRC32 of an image's pixels (the same identity the oracle backends use)."""
    return int(zlib.crc32(np.ascontiguousarray(image).data))


def pose_list(T: NDArray[np.float64] | None) -> list[list[float]] | None:
    return None if T is None else np.asarray(T, dtype=np.float64).tolist()


# --- writing ------------------------------------------------------------------------------------
def check_recording_dir(root: Path | str, *, overwrite: bool = True) -> Path:
    """Refuse a folder a recording cannot go to, creating nothing: a file, a folder that cannot be
    written, a non-empty folder that holds no recording (only an old recording is ever cleared,
    never files of something else), or an existing recording when ``overwrite`` is False."""
    from graspview.outputs import check_output_dir

    root = Path(root)
    try:
        check_output_dir(root, option="the recording folder")
    except GraspViewError as exc:
        raise RecordingError(str(exc)) from exc
    is_recording = (root / MANIFEST).is_file()
    if is_recording and not overwrite:
        raise RecordingError(f"{root} already holds a recording (overwrite=False)")
    if root.exists() and not is_recording and any(root.iterdir()):
        raise RecordingError(
            f"{root} is not empty and holds no recording: record into an empty or new folder"
        )
    return root


class RecordingWriter:
    """Writes one recording folder. ``overwrite`` replaces an existing recording in ``root``.

    PNG and NPZ files are encoded and written by one background thread (zlib and PNG encoding
    release the GIL), so an episode waits only for copies of its arrays; each view's JSON is
    written after its image and arrays, in order. :meth:`flush` waits for them and raises the
    first failure; :meth:`close` flushes. ``background=False`` writes everything inline.
    """

    def __init__(self, root: Path, *, overwrite: bool = True, background: bool = True) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self.root = Path(root)
        check_recording_dir(self.root, overwrite=overwrite)
        self.root.mkdir(parents=True, exist_ok=True)
        for sub in (VIEWS_DIR, ARRAYS_DIR):
            folder = self.root / sub
            folder.mkdir(exist_ok=True)
            for old in folder.iterdir():  # a new recording never mixes with an old one
                if old.is_file():
                    old.unlink()
        for name in (CALLS, RESULT):
            (self.root / name).unlink(missing_ok=True)
        self._calls = (self.root / CALLS).open("a", encoding="utf-8")
        self._seq = 0
        self._pool = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="graspview-recording")
            if background
            else None
        )
        self._pending: list[Any] = []
        self.background_s = 0.0  # time the background thread spent encoding and writing

    @property
    def calls_written(self) -> int:
        return self._seq

    def _submit(self, job: Any, *args: Any) -> None:
        if self._pool is None:
            job(*args)
        else:
            self._pending.append(self._pool.submit(job, *args))

    def flush(self) -> None:
        """Wait for the background writes; raise :class:`RecordingError` if one failed."""
        pending, self._pending = self._pending, []
        errors = [f.exception() for f in pending]
        failed = [e for e in errors if e is not None]
        if failed:
            raise RecordingError(f"writing the recording to {self.root} failed: {failed[0]}")

    def write_manifest(self, manifest: dict[str, Any]) -> None:
        body = {"schema": SCHEMA_NAME, "schema_version": SCHEMA_VERSION, **manifest}
        self._write_json(MANIFEST, body)

    def _write_json(self, relative: str, payload: Any) -> None:
        path = self.root / relative
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(payload, indent=1, allow_nan=False), encoding="utf-8")
        os.replace(tmp, path)  # readers never see a half-written file

    def add_call(self, entry: dict[str, Any]) -> int:
        """Append one call record; returns its sequence number."""
        seq = self._seq
        self._seq += 1
        line = json.dumps({"seq": seq, **plain_json(entry)}, allow_nan=False)
        self._calls.write(line + "\n")
        self._calls.flush()
        return seq

    def _write_npz(self, relative: str, arrays: Mapping[str, NDArray[Any]]) -> None:
        t0 = time.perf_counter()
        # A plain .npz (np.load reads it) written with deflate level 1: model outputs are noisy
        # float32 that level 6 (np.savez_compressed) shrinks by <1% more, 25% slower (measured).
        tmp = self.root / f"{relative}.tmp"
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as z:
            for key, value in arrays.items():
                with z.open(f"{key}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, value, allow_pickle=False)
        os.replace(tmp, self.root / relative)
        self.background_s += time.perf_counter() - t0

    def write_arrays(self, name: str, arrays: Mapping[str, NDArray[Any]]) -> str:
        """``arrays/<name>.npz`` (compressed); returns its path relative to the root."""
        relative = f"{ARRAYS_DIR}/{name}.npz"
        # Copies: the caller may reuse its buffers while the file is being written.
        copies = {k: np.array(v, copy=True) for k, v in arrays.items()}
        self._submit(self._write_npz, relative, copies)
        return relative

    def _write_png(self, relative: str, rgb: NDArray[np.uint8]) -> None:
        from PIL import Image

        t0 = time.perf_counter()
        tmp = self.root / f"{relative}.tmp"
        # compress_level 1: ~3x faster than the default for ~10% more bytes (sim RGB at 640x480).
        Image.fromarray(rgb).save(tmp, format="PNG", compress_level=1)
        os.replace(tmp, self.root / relative)
        self.background_s += time.perf_counter() - t0

    def write_view(self, index: int, observation: Observation, extra: dict[str, Any]) -> None:
        """``views/NNN.png`` + ``views/NNN.json`` (+ ``arrays/view_NNN.npz`` for depth/truth)."""
        stem = f"{index:03d}"
        self._submit(
            self._write_png, f"{VIEWS_DIR}/{stem}.png", np.array(observation.rgb, copy=True)
        )
        arrays: dict[str, NDArray[Any]] = {}
        if observation.depth is not None:
            arrays["depth"] = np.asarray(observation.depth, dtype=np.float32)
        truth = observation.truth
        if truth is not None:
            arrays["truth_depth"] = np.asarray(truth.depth, dtype=np.float32)
            arrays["truth_segmentation"] = np.asarray(truth.segmentation, dtype=np.int32)
        array_file = self.write_arrays(f"view_{stem}", arrays) if arrays else None
        record = {
            "index": index,
            "image": f"{VIEWS_DIR}/{stem}.png",
            "rgb_crc32": image_crc32(observation.rgb),
            "image_hw": list(observation.hw),
            "K": np.asarray(observation.K, dtype=np.float64).tolist(),
            "T_base_cam": pose_list(observation.T_base_cam),
            "timestamp": float(observation.timestamp),
            "depth_model": observation.depth_model,
            "has_depth": observation.depth is not None,
            "has_truth": truth is not None,
            "truth_object_names": None if truth is None else list(truth.object_names),
            "arrays": array_file,
            **plain_json(extra),
        }
        # After its image and arrays (one worker, in order): a view JSON means a complete view.
        self._submit(self._write_json, f"{VIEWS_DIR}/{stem}.json", record)

    def write_result(self, result: dict[str, Any]) -> None:
        self._write_json(RESULT, result)

    def close(self) -> None:
        try:
            self.flush()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            if not self._calls.closed:
                self._calls.close()

    def size_bytes(self) -> int:
        return sum(p.stat().st_size for p in self.root.rglob("*") if p.is_file())


# --- reading ------------------------------------------------------------------------------------
def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise RecordingError(f"the recording is missing {path}")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise RecordingError(f"{path} is not valid JSON: {exc}") from exc


def check_schema(manifest: Any, where: Path) -> None:
    """Raise :class:`RecordingSchemaError` unless ``manifest`` is this schema at this version."""
    if not isinstance(manifest, dict) or manifest.get("schema") != SCHEMA_NAME:
        got = manifest.get("schema") if isinstance(manifest, dict) else type(manifest).__name__
        raise RecordingSchemaError(f"{where} is not a graspview recording (schema {got!r})")
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise RecordingSchemaError(
            f"{where} has recording schema version {version!r}; this graspview reads version "
            f"{SCHEMA_VERSION} only (recorded with graspview "
            f"{manifest.get('graspview_version', 'unknown')})"
        )


@contextlib.contextmanager
def _malformed(path: Path) -> Iterator[None]:
    """Values of the wrong type or shape in a recording's JSON (a hand-edited or damaged file)
    become a :class:`RecordingError` naming the file, not a ``KeyError`` deep inside."""
    try:
        yield
    except RecordingError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError) as exc:
        raise RecordingError(f"{path} is malformed ({type(exc).__name__}: {exc})") from exc


@dataclasses.dataclass(frozen=True)
class RecordedView:
    """One capture read back: the observation as the robot returned it and the robot state."""

    index: int
    observation: Observation
    T_base_tcp: NDArray[np.float64] | None
    joint_positions: NDArray[np.float64] | None


class Recording:
    """A recording folder, checked on open. ``views`` load lazily and are checksummed."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise RecordingError(f"no recording folder at {self.root}")
        self.manifest: dict[str, Any] = _read_json(self.root / MANIFEST)
        check_schema(self.manifest, self.root / MANIFEST)
        self.calls: list[dict[str, Any]] = self._read_calls()
        with _malformed(self.root / CALLS):
            self.view_records: list[dict[str, Any]] = self._read_view_records()
        result_path = self.root / RESULT
        self.result: dict[str, Any] | None = (
            _read_json(result_path) if result_path.exists() else None
        )
        if self.manifest.get("complete") and self.result is None:
            raise RecordingError(
                f"the manifest says the episode finished but {result_path} is missing"
            )
        self._views: dict[int, RecordedView] = {}

    @classmethod
    def open(cls, root: Path | str) -> Recording:
        return cls(Path(root))

    @property
    def complete(self) -> bool:
        return bool(self.manifest.get("complete"))

    def _read_calls(self) -> list[dict[str, Any]]:
        path = self.root / CALLS
        if not path.is_file():
            raise RecordingError(f"the recording is missing {path}")
        calls = []
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise RecordingError(f"{path} is not UTF-8 text: {exc}") from exc
        for n, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except (json.JSONDecodeError, RecursionError) as exc:
                raise RecordingError(f"{path} line {n} is not valid JSON: {exc}") from exc
            if not isinstance(entry, dict) or "kind" not in entry or "method" not in entry:
                raise RecordingError(f"{path} line {n} is not a call record")
            calls.append(entry)
        return calls

    def _read_view_records(self) -> list[dict[str, Any]]:
        indices = sorted(
            int(c["view"]) for c in self.calls if c["kind"] == "robot" and c["method"] == "capture"
        )
        if indices != list(range(len(indices))):
            raise RecordingError(f"{self.root / CALLS}: capture indices {indices} are not 0..n-1")
        records = []
        for i in indices:
            path = self.root / VIEWS_DIR / f"{i:03d}.json"
            if not path.is_file() and not self.manifest.get("complete"):
                # A recording cut short (a crash) may lose the views still being written: keep
                # the complete ones before it.
                break
            record = _read_json(path)
            if not isinstance(record, dict):
                raise RecordingError(f"{path} is not a view record (a JSON object)")
            for key in ("image", "rgb_crc32", "K", "T_base_cam", "timestamp"):
                if key not in record:
                    raise RecordingError(f"{self.root / VIEWS_DIR / f'{i:03d}.json'} lacks {key!r}")
            records.append(record)
        return records

    def __len__(self) -> int:
        return len(self.view_records)

    def verify(self) -> None:
        """Read every view (image checksums included) and every arrays file the recording
        references; raise :class:`RecordingError` naming the first damaged or missing file. A
        replay calls it first, so a damaged recording is refused before anything runs."""
        for i in range(len(self)):
            self.view(i)
        referenced = {str(c["arrays"]) for c in self.calls if isinstance(c.get("arrays"), str)}
        final = self.manifest.get("final_arrays")
        if isinstance(final, str):
            referenced.add(final)
        for relative in sorted(referenced):
            self.arrays(relative)

    def arrays(self, relative: str) -> dict[str, NDArray[Any]]:
        """All arrays of ``arrays/<name>.npz`` (``relative`` as written in the JSON files)."""
        path = self.root / relative
        if not path.is_file():
            raise RecordingError(f"the recording is missing {path}")
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except Exception as exc:  # zipfile.BadZipFile, ValueError, EOFError, zlib.error ...
            raise RecordingError(f"{path} is not a readable NPZ file: {exc}") from exc

    def view(self, index: int) -> RecordedView:
        if not 0 <= index < len(self.view_records):
            raise RecordingError(
                f"the recording has {len(self)} views; view {index} does not exist"
            )
        if index not in self._views:
            with _malformed(self.root / VIEWS_DIR / f"{index:03d}.json"):
                self._views[index] = self._load_view(self.view_records[index])
        return self._views[index]

    def _load_view(self, record: dict[str, Any]) -> RecordedView:
        from PIL import Image, UnidentifiedImageError

        png = self.root / record["image"]
        if not png.is_file():
            raise RecordingError(f"the recording is missing {png}")
        try:
            with Image.open(png) as im:
                rgb = np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
        except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
            raise RecordingError(f"{png} is not a readable PNG image: {exc}") from exc
        except Image.DecompressionBombError as exc:
            raise RecordingError(f"{png} is too large to decode safely: {exc}") from exc
        if image_crc32(rgb) != int(record["rgb_crc32"]):
            raise RecordingError(f"{png} does not match the checksum recorded with it (corrupted)")
        arrays = self.arrays(record["arrays"]) if record.get("arrays") else {}
        truth = None
        if record.get("has_truth"):
            if "truth_depth" not in arrays or "truth_segmentation" not in arrays:
                raise RecordingError(f"{self.root / record['arrays']} lacks the simulator truth")
            truth = GroundTruth(
                depth=arrays["truth_depth"].astype(np.float32),
                segmentation=arrays["truth_segmentation"].astype(np.int32),
                object_names=tuple(record.get("truth_object_names") or ()),
            )
        depth = None
        if record.get("has_depth"):
            if "depth" not in arrays:
                raise RecordingError(f"{self.root / record['arrays']} lacks the sensor depth")
            depth = arrays["depth"].astype(np.float32)
        observation = Observation(
            rgb=rgb,
            K=np.asarray(record["K"], dtype=np.float64),
            T_base_cam=np.asarray(record["T_base_cam"], dtype=np.float64),
            timestamp=float(record["timestamp"]),
            depth=depth,
            depth_model=record.get("depth_model"),
            truth=truth,
        )
        tcp = record.get("T_base_tcp")
        q = record.get("joint_positions")
        return RecordedView(
            index=int(record["index"]),
            observation=observation,
            T_base_tcp=None if tcp is None else np.asarray(tcp, dtype=np.float64),
            joint_positions=None if q is None else np.asarray(q, dtype=np.float64),
        )

    def robot_calls(self, method: str | None = None) -> list[dict[str, Any]]:
        return [
            c
            for c in self.calls
            if c["kind"] == "robot" and (method is None or c["method"] == method)
        ]

    def model_calls(self, stage: str) -> list[dict[str, Any]]:
        return [c for c in self.calls if c["kind"] == "model" and c.get("stage") == stage]

    def final_arrays(self) -> dict[str, NDArray[Any]]:
        """``arrays/final.npz`` (captured masks, clouds, grasp), empty when not written."""
        final = self.manifest.get("final_arrays")
        return self.arrays(final) if final else {}

    def config(self) -> Any:
        """The recorded :class:`~graspview.pipeline.PipelineConfig`."""
        from graspview.pipeline import PipelineConfig

        recorded = self.manifest.get("config")
        fields = recorded.get("fields") if isinstance(recorded, dict) else None
        known = {f.name for f in dataclasses.fields(PipelineConfig)}
        unknown = sorted(set(fields) - known) if isinstance(fields, dict) else []
        if unknown:
            # Settings it would drop (a flat configuration of an older GraspView, say): replaying
            # with defaults in their place would not be this episode.
            raise RecordingError(
                f"{self.root / MANIFEST}: the recorded configuration has settings this version "
                f"does not know ({', '.join(unknown)}); record the episode again"
            )
        with _malformed(self.root / MANIFEST):
            raw = from_json_value(recorded)
        if isinstance(raw, PipelineConfig):
            return raw
        raise RecordingError(f"{self.root / MANIFEST}: 'config' is not a PipelineConfig")
