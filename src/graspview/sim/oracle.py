"""``oracle`` grounding and segmentation: the simulator's segmentation buffer (simulation only).

These are labelled upper bounds, not perception: they read ``Observation.truth``, so they live
beside the simulator rather than among the perception backends. The protocols take only an image,
so each oracle keeps a :class:`TruthBook` that maps an image (by a checksum of its pixels) to the
:class:`GroundTruth` captured with it; call ``observe(observation)`` for every capture (the
grounder and segmenter may share one book).

Query resolution (:mod:`graspview.sim.query`): the object library's ``query_score`` (kind,
aliases, colour words) through :func:`~graspview.sim.query.make_library_resolver`, given the
scene's object records (``Scene.objects``) or, without them, kinds read from the names (``"mug_2"``
is a mug); or any other :data:`~graspview.sim.query.Resolver`, such as
:func:`~graspview.sim.query.resolve_query_by_name`.
"""

from __future__ import annotations

import zlib
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from graspview.perception.base import (
    EmptyMaskError,
    InvalidImageError,
    Mask,
    Prompts,
    TargetNotFound,
    check_image,
)
from graspview.robots.base import GroundTruth, Observation
from graspview.sim.query import Resolver, make_library_resolver


def image_key(image: NDArray[np.uint8]) -> tuple[tuple[int, ...], int]:
    """A cheap identity for an image: its shape and a CRC32 of its pixels."""
    return tuple(image.shape), zlib.crc32(np.ascontiguousarray(image).data)


class TruthBook:
    """Remembers the simulator truth of the last ``capacity`` captured images."""

    def __init__(self, capacity: int = 16) -> None:
        if capacity < 1:
            raise ValueError("TruthBook capacity must be >= 1")
        self.capacity = capacity
        self._entries: OrderedDict[tuple[tuple[int, ...], int], GroundTruth] = OrderedDict()

    def observe(self, observation: Observation) -> None:
        if observation.truth is None:
            raise ValueError(
                "the observation carries no simulator truth: the oracle backends work only in "
                "simulation"
            )
        self.add(observation.rgb, observation.truth)

    def add(self, image: NDArray[np.uint8], truth: GroundTruth) -> None:
        check_image(image)
        if truth.segmentation.shape != image.shape[:2]:
            raise InvalidImageError(
                f"truth segmentation {truth.segmentation.shape} does not match image "
                f"{image.shape[:2]}"
            )
        key = image_key(image)
        self._entries[key] = truth
        self._entries.move_to_end(key)
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)

    def lookup(self, image: NDArray[np.uint8]) -> GroundTruth:
        check_image(image)
        truth = self._entries.get(image_key(image))
        if truth is None:
            raise ValueError(
                "the oracle has no simulator truth for this image: call observe(observation) "
                "with the capture it came from first"
            )
        return truth


def _interior_point(mask: NDArray[np.bool_]) -> tuple[float, float]:
    """The mask pixel farthest from the mask's boundary, as ``(u, v)``."""
    from scipy.ndimage import distance_transform_edt

    dist = distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(dist)), mask.shape)
    return float(u), float(v)


class OracleGrounder:
    """The ``oracle`` Grounder: the target's box and an interior point from the segmentation."""

    name = "oracle"

    def __init__(
        self,
        book: TruthBook | None = None,
        resolver: Resolver | None = None,
        objects: Sequence[object] = (),
    ) -> None:
        self.book = book if book is not None else TruthBook()
        self.resolver = resolver if resolver is not None else make_library_resolver(objects)

    def observe(self, observation: Observation) -> None:
        self.book.observe(observation)

    def ground(self, image: NDArray[np.uint8], query: str) -> Prompts:
        truth = self.book.lookup(image)
        index = self.resolver(query, truth.object_names)
        name = truth.object_names[index]
        mask = truth.segmentation == index
        if not mask.any():
            raise TargetNotFound(query, f"{name} is not visible in this image")
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        # Box corners on the outer pixel edges: [x0, y0, x1, y1] encloses every mask pixel.
        box = [cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5]
        return Prompts(
            boxes=np.array([box], dtype=np.float64),
            points=np.array([_interior_point(mask)], dtype=np.float64),
            point_labels=np.array([1], dtype=np.int64),
            scores=np.array([1.0]),
            label=name,
            source="oracle",
        )


class OracleSegmenter:
    """The ``oracle`` Segmenter: the segmentation buffer's mask of the prompted object.

    The object is the one named by ``prompts.label`` when that is an object name (prompts from the
    oracle grounder); otherwise the object with the most pixels inside the best box and under the
    foreground points (prompts from any other grounder or a user).
    """

    name = "oracle"

    def __init__(self, book: TruthBook | None = None) -> None:
        self.book = book if book is not None else TruthBook()

    def observe(self, observation: Observation) -> None:
        self.book.observe(observation)

    def segment(self, image: NDArray[np.uint8], prompts: Prompts) -> Mask:
        truth = self.book.lookup(image)
        if prompts.empty:
            raise ValueError("the oracle segmenter needs at least one box or point prompt")
        seg = truth.segmentation
        if prompts.label in truth.object_names:
            index = truth.object_names.index(prompts.label)
        else:
            index = self._vote(seg, prompts)
        mask = seg == index
        if not mask.any():
            raise EmptyMaskError(
                f"the prompted object {truth.object_names[index]!r} is not visible"
            )
        return Mask(mask=mask, score=1.0, source="oracle")

    @staticmethod
    def _vote(seg: NDArray[np.int32], prompts: Prompts) -> int:
        H, W = seg.shape
        votes = np.zeros(int(seg.max(initial=-1)) + 1, dtype=np.int64)
        if len(prompts.boxes):
            order = (
                np.argsort(-prompts.scores) if len(prompts.scores) == len(prompts.boxes) else [0]
            )
            x0, y0, x1, y1 = prompts.boxes[int(order[0])]
            r0, r1 = int(np.clip(np.ceil(y0), 0, H)), int(np.clip(np.floor(y1) + 1, 0, H))
            c0, c1 = int(np.clip(np.ceil(x0), 0, W)), int(np.clip(np.floor(x1) + 1, 0, W))
            inside = seg[r0:r1, c0:c1]
            votes += np.bincount(inside[inside >= 0].ravel(), minlength=len(votes))
        for (u, v), label in zip(prompts.points, prompts.point_labels):
            r, c = round(v), round(u)
            if 0 <= r < H and 0 <= c < W and seg[r, c] >= 0:
                # A foreground click names its object outright; a background click vetoes it.
                votes[seg[r, c]] += H * W if label == 1 else -H * W
        if len(votes) == 0 or votes.max() <= 0:
            raise EmptyMaskError("no object lies under the prompts")
        return int(np.argmax(votes))


def make_oracle_grounder(
    book: TruthBook | None = None, resolver: Resolver | None = None, objects: Sequence[object] = ()
) -> OracleGrounder:
    """Registry factory of the ``oracle`` grounder (``objects``: e.g. ``Scene.objects``)."""
    return OracleGrounder(book, resolver, objects)


def make_oracle_segmenter(book: TruthBook | None = None) -> OracleSegmenter:
    """Registry factory of the ``oracle`` segmentation backend."""
    return OracleSegmenter(book)
