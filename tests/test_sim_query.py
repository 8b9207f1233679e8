"""Text queries against the object library: kinds, aliases, colour words, placed objects."""

from __future__ import annotations

import pytest

from graspview.sim import query
from graspview.sim.types import ObjectInfo


def test_name_lookup_for_queries() -> None:
    assert query.kind_from_query("the red ketchup bottle") == "ketchup"
    assert query.kind_from_query("Pick up the translucent bottle.") == "bottle"
    assert query.kind_from_query("grasp the star fruit") == "carambola"
    assert query.kind_from_query("the roll of tape") == "tape"
    assert query.kind_from_name("Cereal_Box") == "cereal_box"
    assert query.kind_from_name("starfruit") == "carambola"
    # Colour disambiguates among candidates sharing an alias.
    boxes = ("cereal_box", "cracker_box", "tissue_box")
    assert query.query_score("the blue box", "tissue_box", "blue") > query.query_score(
        "the blue box", "cracker_box", "red"
    )
    assert query.query_score("the green mango", "mango") < query.query_score("the mango", "mango")
    assert query.kind_from_query("cracker box", boxes) == "cracker_box"
    with pytest.raises(ValueError, match="names none of"):
        query.kind_from_query("the purple elephant")
    with pytest.raises(ValueError, match="unknown object kind"):
        query.kind_from_name("elephant")


def test_best_object_for_query_uses_instance_colours() -> None:
    placed = [
        ObjectInfo("cereal_box", "cereal_box_0", 0.35, (0.19, 0.07, 0.27), False, colour="red"),
        ObjectInfo("tissue_box", "tissue_box_0", 0.15, (0.23, 0.12, 0.09), False, colour="blue"),
        ObjectInfo("bottle", "bottle", 0.12, (0.065, 0.065, 0.208), True, True, colour="clear"),
    ]
    assert query.best_object_for_query("the blue box", placed).name == "tissue_box_0"
    assert query.best_object_for_query("the red box", placed).name == "cereal_box_0"
    assert query.best_object_for_query("the transparent bottle", placed).name == "bottle"
    with pytest.raises(ValueError, match="names none of the objects present"):
        query.best_object_for_query("the banana", placed)
