"""The ``oracle`` grounder and segmenter on a synthetic segmentation buffer."""

from __future__ import annotations

import numpy as np
import pytest

from graspview.perception.base import EmptyMaskError, InvalidImageError, Prompts, TargetNotFound
from graspview.robots.base import GroundTruth, Observation
from graspview.sim.oracle import OracleGrounder, OracleSegmenter, TruthBook
from graspview.sim.query import make_library_resolver, resolve_query_by_name

NAMES = ("red_mug_0", "blue_mug_1", "bottle_2", "banana_3")


def observation(seed: int = 0) -> Observation:
    seg = np.full((60, 80), -1, dtype=np.int32)
    seg[10:20, 5:25] = 0  # red mug
    seg[30:50, 40:60] = 1  # blue mug
    seg[5:15, 60:70] = 2  # bottle; the banana (3) is fully hidden
    rgb = np.random.default_rng(seed).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    truth = GroundTruth(depth=np.ones((60, 80), np.float32), segmentation=seg, object_names=NAMES)
    return Observation(rgb=rgb, K=np.eye(3), T_base_cam=np.eye(4), timestamp=0.0, truth=truth)


def test_query_resolution_by_name_words() -> None:
    assert resolve_query_by_name("pick up the red mug", NAMES) == 0
    assert resolve_query_by_name("Blue mugs", NAMES) == 1
    assert resolve_query_by_name("bottle_2", NAMES) == 2
    with pytest.raises(TargetNotFound, match="ambiguous"):
        resolve_query_by_name("the mug", NAMES)
    with pytest.raises(TargetNotFound, match="'kettle'"):
        resolve_query_by_name("kettle", NAMES)
    with pytest.raises(TargetNotFound, match="names no object"):
        resolve_query_by_name("pick it up", NAMES)


def test_grounder_box_point_and_segmenter_mask() -> None:
    obs = observation()
    book = TruthBook()
    grounder, segmenter = OracleGrounder(book, resolve_query_by_name), OracleSegmenter(book)
    grounder.observe(obs)
    prompts = grounder.ground(obs.rgb, "the blue mug")
    assert prompts.label == "blue_mug_1" and prompts.source == "oracle"
    np.testing.assert_allclose(prompts.boxes, [[39.5, 29.5, 59.5, 49.5]])
    u, v = prompts.points[0]
    assert obs.truth.segmentation[int(v), int(u)] == 1
    mask = segmenter.segment(obs.rgb, prompts)
    np.testing.assert_array_equal(mask.mask, obs.truth.segmentation == 1)
    assert mask.score == 1.0 and mask.area == 400


def test_segmenter_follows_foreign_prompts() -> None:
    obs = observation()
    segmenter = OracleSegmenter()
    segmenter.observe(obs)
    box = Prompts(boxes=np.array([[0.0, 0.0, 30.0, 25.0]]), scores=np.array([0.9]), label="cup")
    assert segmenter.segment(obs.rgb, box).area == 200  # the red mug fills that box
    click = Prompts(points=np.array([[65.0, 10.0]]), point_labels=np.array([1]))
    assert segmenter.segment(obs.rgb, click).mask[10, 65]
    with pytest.raises(EmptyMaskError):
        segmenter.segment(obs.rgb, Prompts(boxes=np.array([[0.0, 55.0, 10.0, 59.0]])))
    with pytest.raises(ValueError, match="at least one"):
        segmenter.segment(obs.rgb, Prompts())


def test_hidden_unknown_and_unobserved_inputs() -> None:
    obs = observation()
    grounder = OracleGrounder(resolver=resolve_query_by_name)
    with pytest.raises(ValueError, match="observe"):
        grounder.ground(obs.rgb, "red mug")
    grounder.observe(obs)
    with pytest.raises(TargetNotFound, match="not visible"):
        grounder.ground(obs.rgb, "banana")
    with pytest.raises(TargetNotFound, match="kettle"):
        grounder.ground(obs.rgb, "kettle")
    with pytest.raises(InvalidImageError):
        grounder.ground(obs.rgb.astype(np.float32), "red mug")
    with pytest.raises(ValueError, match="only in simulation"):
        grounder.observe(Observation(obs.rgb, np.eye(3), np.eye(4), 0.0))


def test_book_forgets_oldest() -> None:
    book = TruthBook(capacity=2)
    observations = [observation(seed) for seed in range(3)]
    for obs in observations:
        book.observe(obs)
    with pytest.raises(ValueError):
        book.lookup(observations[0].rgb)
    assert book.lookup(observations[2].rgb) is observations[2].truth


def test_library_resolver_uses_kinds_aliases_and_colours() -> None:
    names = ("ketchup", "bottle", "mug", "mug_2", "cereal_box")

    class Record:
        def __init__(self, name: str, kind: str, colour: str) -> None:
            self.name, self.kind, self.colour = name, kind, colour

    records = [Record("mug", "mug", "blue"), Record("mug_2", "mug", "red")]
    resolve = make_library_resolver(records)
    assert resolve("the translucent bottle", names) == 1
    assert resolve("tomato sauce", names) == 0
    assert resolve("grab the red cup", names) == 3  # alias "cup" + the instance colour
    with pytest.raises(TargetNotFound, match="ambiguous"):
        make_library_resolver()("the mug", names)  # two mugs, no colours known
    with pytest.raises(TargetNotFound, match="kettle"):
        resolve("kettle", names)
