"""The backend catalogue against the package metadata: every extra a backend names exists."""

from __future__ import annotations

from pathlib import Path

import pytest

from graspview import registry

tomllib = pytest.importorskip(
    "tomllib", reason="tomllib is in the standard library from Python 3.11"
)

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"


def test_every_backend_extra_is_defined_in_pyproject() -> None:
    extras = set(tomllib.loads(PYPROJECT.read_text())["project"]["optional-dependencies"])
    specs = registry.all_specs()
    assert specs, "the catalogue is empty"
    named = {(s.stage, s.name): s.extra for s in specs if s.extra}
    undefined = {k: v for k, v in named.items() if v not in extras}
    # `pip install 'graspview[X]'` for an X pyproject does not define installs nothing, silently.
    assert not undefined, f"backends name extras pyproject.toml does not define: {undefined}"


def test_a_missing_dependency_names_its_extra_and_hint() -> None:
    from graspview.errors import MissingExtraError

    spec = registry.spec("planner", "graspnet")
    try:
        registry.check_available("planner", "graspnet")
    except MissingExtraError as exc:
        assert f"graspview[{spec.extra}]" in str(exc)
        assert "graspnet-baseline" in str(exc)
    else:
        pytest.skip("graspnetAPI is installed here: nothing is missing")


def test_every_factory_in_the_catalogue_names_a_defined_callable() -> None:
    # backends.toml is data: a module moved or renamed must not leave a stale factory path behind.
    # Checked from the source text, so no backend's heavy dependencies are imported.
    import ast

    src = PYPROJECT.parent / "src"
    for s in registry.all_specs():
        module, _, attr = s.factory.partition(":")
        base = src.joinpath(*module.split("."))
        path = base.with_suffix(".py") if base.with_suffix(".py").exists() else base / "__init__.py"
        assert path.exists(), f"{s.stage}/{s.name}: no module {module}"
        tree = ast.parse(path.read_text())
        defined = {n.name for n in tree.body if isinstance(n, ast.FunctionDef | ast.ClassDef)} | {
            t.id
            for n in tree.body
            if isinstance(n, ast.Assign)
            for t in n.targets
            if isinstance(t, ast.Name)
        }
        assert attr in defined, f"{s.stage}/{s.name}: {module} defines no {attr}"


def test_a_registered_backend_replaces_the_builtin_of_that_name() -> None:
    before = registry.spec("scorer", "random")
    try:
        registry.register("scorer", "random", "x:y", "a stand-in")
        assert registry.spec("scorer", "random").factory == "x:y"
    finally:
        registry._REGISTRY["scorer"]["random"] = before


def test_an_option_a_backend_does_not_take_is_refused_by_name() -> None:
    from graspview.errors import UsageError

    with pytest.raises(UsageError, match=r"takes no option 'grid_widht'; it takes: .*grid_width"):
        registry.check_options("geometry", "mvs", {"grid_widht": 480})
    registry.check_options("geometry", "mvs", {"grid_width": 480})  # an MVSConfig field
    with pytest.raises(UsageError, match=r"option 'seed' cannot be 'x' \(expected int\)"):
        registry.check_options("scorer", "random", {"seed": "x"})
    with pytest.raises(UsageError, match="takes no option 'temperature'"):
        registry.check_options("scorer", "vlm", {"base_url": "http://h", "temperature": 0.2})
    # the vlm scorer passes its other options to the vlm backend it names
    registry.check_options("scorer", "vlm", {"vlm_backend": "openai", "timeout_s": 5})
    with pytest.raises(UsageError, match="takes no option 'timeout_s'"):
        registry.check_options("scorer", "vlm", {"vlm_backend": "transformers", "timeout_s": 5})


def test_objects_the_simulator_hands_its_stand_ins_are_not_type_checked() -> None:
    registry.check_options("grounding", "oracle", {"objects": (object(),)})


def test_every_options_source_in_the_catalogue_exists() -> None:
    for s in registry.all_specs():
        if s.options_from and s.options_from != "vlm" and s.available():
            assert registry.accepted_options(s.stage, s.name) is not None, f"{s.stage}/{s.name}"


def test_a_backend_that_takes_any_keyword_gets_its_options_unchecked(monkeypatch) -> None:
    registry._ensure_builtin()
    monkeypatch.setitem(registry._REGISTRY, "fake", {})
    registry.register("fake", "open", "graspview.registry:register", "takes named options")
    with pytest.raises(Exception, match="takes no option 'colour'"):
        registry.check_options("fake", "open", {"colour": "red"})
    registry.register("fake", "any", "builtins:dict", "takes any keyword")
    registry.check_options("fake", "any", {"colour": "red"})  # the backend's to check
