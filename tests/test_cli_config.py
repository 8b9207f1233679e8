"""The configuration tree against the CLI: every episode option of ``graspview demo`` and
``graspview clear`` sets one field of the tree with the tree's own default, every field carries a
one-line docstring, and a configuration survives JSON and ``--config`` unchanged."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
from enum import Enum
from pathlib import Path

import pytest
from typer.testing import CliRunner

from graspview import cli
from graspview.commands.clear import CLEAR_CLI_FLAGS
from graspview.commands.demo import DEMO_CLI_FLAGS, demo_config_from_cli
from graspview.demo import (
    DEMO_FLAGS,
    DemoConfig,
    demo_config,
    flag_value,
    load_demo_config,
    with_flags,
)
from graspview.errors import UsageError
from graspview.pipeline import PipelineConfig, config_from_dict, config_to_dict

# The options of the commands themselves (where to write, what to print), not of the episode.
DEMO_OWN = {"ctx", "out", "record", "quiet", "config"}
CLEAR_OWN = {
    "ctx", "query", "layout", "objects", "seed", "rounds", "max_failures", "policy", "out",
    "fresh", "quiet",
}  # fmt: skip


def _defaults(command: object) -> dict[str, object]:
    out = {}
    for name, p in inspect.signature(command).parameters.items():  # type: ignore[arg-type]
        default = p.default
        out[name] = default.value if isinstance(default, Enum) else default
    return out


@pytest.mark.parametrize(
    ("command", "flags", "own"),
    [(cli.demo, DEMO_CLI_FLAGS, DEMO_OWN), (cli.clear, CLEAR_CLI_FLAGS, CLEAR_OWN)],
)
def test_every_episode_option_sets_the_tree_with_its_default(command, flags, own) -> None:
    defaults = _defaults(command)
    assert set(defaults) - own == set(flags), "an option is neither the command's nor the tree's"
    tree = DemoConfig()
    for option, flag in flags.items():
        assert flag in DEMO_FLAGS
        assert defaults[option] == flag_value(tree, flag), f"--{option} default differs"


def test_every_flag_names_a_field_of_the_tree() -> None:
    config = DemoConfig()
    for flag, path in DEMO_FLAGS.items():
        if flag == "scorer_options":  # a mapping entry: absent until set
            continue
        node: object = config
        for part in path.split("."):
            assert hasattr(node, part), f"{flag}: {path}"
            node = getattr(node, part)


def _config_classes() -> list[type]:
    """DemoConfig and every configuration dataclass below it."""
    import typing

    found: list[type] = []

    def walk(cls: type) -> None:
        if cls not in found:
            found.append(cls)
            for hint in typing.get_type_hints(cls).values():
                if isinstance(hint, type) and dataclasses.is_dataclass(hint):
                    walk(hint)

    walk(DemoConfig)
    return found


def test_every_field_of_the_episode_tree_has_a_docstring() -> None:
    # The tree's own classes (graspview.demo, graspview.pipeline.config); the stages' tuning
    # dataclasses below them (fusion, refinement, extraction) document their fields in comments.
    import graspview.demo
    import graspview.pipeline.config

    modules = (graspview.demo, graspview.pipeline.config)
    owned = {c.__name__ for c in _config_classes() if c.__module__ in {m.__name__ for m in modules}}
    assert owned >= {"DemoConfig", "PipelineConfig", "NBVConfig", "SceneConfig"}
    for module in modules:
        tree = ast.parse(Path(str(module.__file__)).read_text())
        for node in tree.body:
            if not isinstance(node, ast.ClassDef) or node.name not in owned:
                continue
            for i, stmt in enumerate(node.body):
                if isinstance(stmt, ast.AnnAssign):
                    after = node.body[i + 1] if i + 1 < len(node.body) else None
                    documented = isinstance(after, ast.Expr) and isinstance(
                        getattr(after, "value", None), ast.Constant
                    )
                    assert documented, f"{node.name}.{ast.unparse(stmt.target)} has no docstring"


def test_the_tree_survives_json() -> None:
    config = demo_config(mode="sv", nbv=0, occlusion="medium", seed=7, geometry_noise="pose",
                         fusion_refine=True, scorer_options={"best_view": True})  # fmt: skip
    again = config_from_dict(DemoConfig, json.loads(json.dumps(config_to_dict(config))))
    assert again == config
    assert config_from_dict(PipelineConfig, {}) == PipelineConfig()


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"pipeline": {"nbv": {"budgte": 3}}}, r"config\.pipeline\.nbv has no setting 'budgte'"),
        ({"pipeline": {"nbv": {"budget": "three"}}}, r"config\.pipeline\.nbv\.budget"),
        ({"pipeline": {"fusion": {"refine": 1}}}, "true or false"),
        ({"scene": {"distance_m": float("nan")}}, "finite"),
        ({"pipeline": {"mode": "stereo"}}, "mode must be one of"),
        ([1, 2], "table of settings"),
    ],
)
def test_a_bad_configuration_is_refused_by_name(data, match) -> None:
    with pytest.raises(UsageError, match=match):
        config_from_dict(DemoConfig, data)


def test_flags_are_checked_once_all_are_set() -> None:
    # sv then nbv 0, or nbv 0 then sv: the same configuration either way
    assert with_flags(DemoConfig(), nbv=0, mode="sv") == with_flags(DemoConfig(), mode="sv", nbv=0)
    with pytest.raises(UsageError, match="unknown episode option 'nvb'"):
        demo_config(nvb=3)
    with pytest.raises(UsageError, match="--nbv"):
        demo_config(nbv=0)


def test_config_file_with_command_line_overrides(tmp_path: Path) -> None:
    ran = demo_config(mode="sv", nbv=0, seed=5, occlusion="medium")
    result = tmp_path / "result.json"
    result.write_text(json.dumps({"status": "success", "config": config_to_dict(ran)}))
    assert load_demo_config(result) == ran
    values = {name: flag_value(DemoConfig(), flag) for name, flag in DEMO_CLI_FLAGS.items()}
    # only what was typed overrides the file; the defaults of the other options do not
    again = demo_config_from_cli({**values, "seed": 6}, {"seed"}, result)
    assert again == with_flags(ran, seed=6)
    toml = tmp_path / "episode.toml"
    toml.write_text('query = "the banana"\n[pipeline.nbv]\nbudget = 3\n')
    assert load_demo_config(toml) == demo_config(query="the banana", nbv=3)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(UsageError, match=r"broken\.json: cannot read it"):
        load_demo_config(tmp_path / "broken.json")


def test_demo_refuses_a_bad_config_file_before_running(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"pipeline": {"nbv": {"budget": 99}}}))
    out = tmp_path / "out"
    res = CliRunner().invoke(cli.app, ["demo", "--config", str(bad), "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert "--nbv must be between 1 and 20" in res.output
    assert not out.exists()


def test_a_written_configuration_holds_no_secret() -> None:
    from graspview.pipeline import shareable

    config = demo_config(scorer="vlm", scorer_options={"api_key": "sk-123", "model": "m"})
    tree = shareable(config_to_dict(config))
    assert tree["pipeline"]["backends"]["options"]["scorer"] == {
        "api_key": "<redacted>",
        "model": "m",
    }
    assert "sk-123" not in json.dumps(tree)
