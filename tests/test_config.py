"""The build-map config: the shipped defaults validate; unknown keys and bad values are one-line errors naming them."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from semcli.config import DEFAULT_BUILD_MAP_CONFIG, BuildMapConfig, load_build_map_config, merge, parse_override
from semcli.errors import InputError


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "user.yaml"
    p.write_text(text)
    return p


def test_shipped_defaults_validate() -> None:
    cfg = load_build_map_config()
    assert DEFAULT_BUILD_MAP_CONFIG.is_file()
    assert cfg.map.resolution > 0 and cfg.cloud.max_depth > cfg.cloud.min_depth
    assert cfg.segmenter.kind in ("recorded", "model")


def test_yaml_shows_every_declared_default() -> None:
    """The parameters are declared once (the pydantic model); the shipped YAML names every key with that value."""
    shown = yaml.safe_load(DEFAULT_BUILD_MAP_CONFIG.read_text(encoding="utf-8"))
    declared = BuildMapConfig().model_dump(mode="json")
    assert shown == declared


def test_user_file_changes_only_what_it_names(tmp_path: Path) -> None:
    default = load_build_map_config()
    cfg = load_build_map_config(_write(tmp_path, "map:\n  resolution: 0.05\npose:\n  source: static\n"))
    assert cfg.map.resolution == 0.05
    assert cfg.pose.source == "static"
    assert cfg.map.size == default.map.size
    assert cfg.fusion == default.fusion


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("fusion:\n  class_dominanse: 0.8\n", "fusion.class_dominanse: unknown key"),
        ("mapp:\n  size: [1, 1]\n", "mapp: unknown key"),
        ("fusion:\n  class_dominance: 1.5\n", "fusion.class_dominance:"),
        ("fusion:\n  class_dominance: 0\n", "fusion.class_dominance:"),
        ("pose:\n  source: gps\n", "pose.source:"),
        ("fusion:\n  dynamic_classes: [person, cat]\n", "fusion.dynamic_classes: unknown class 'cat' (the classes"),
        ("fusion:\n  dynamic_classes: [person, stairs]\n", "fusion.dynamic_classes: 'stairs' is walkable: a dynamic"),
        ("colors:\n  stairs: blue\n", "colors.stairs:"),
        ("cloud:\n  stride: 0\n", "cloud.stride:"),
        ("map:\n  size: [12, -1]\n", "map.size.1:"),
        ("cloud:\n  min_depth: 3\n  max_depth: 2\n", "cloud: max_depth must be greater than min_depth"),
        ("fusion:\n  min_variance: 0.02\n", "fusion: need 0 < min_variance <= max_variance (got 0.02, 0.01)"),
        ("fusion:\n  min_variance: 2e-3\n  max_variance: 1e-3\n", "fusion: need 0 < min_variance <= max_variance"),
    ],
)
def test_bad_key_or_value_names_file_and_key(tmp_path: Path, text: str, key: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_build_map_config(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    assert key in msg


def test_malformed_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"user\.yaml: not valid YAML"):
        load_build_map_config(_write(tmp_path, "map: [unclosed\n"))
    with pytest.raises(InputError, match=r"nope\.yaml: config file not found"):
        load_build_map_config(tmp_path / "nope.yaml")
    with pytest.raises(InputError, match="top level"):
        load_build_map_config(_write(tmp_path, "- a\n- b\n"))
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"map:\n  size: \xff\xfe\n")
    with pytest.raises(InputError, match=r"binary\.yaml: not a UTF-8 text file \(byte 13\)"):
        load_build_map_config(binary)
    with pytest.raises(InputError, match=r": is a folder, not a config file"):
        load_build_map_config(tmp_path)


def test_set_overrides() -> None:
    assert parse_override("pose.height=0.8") == {"pose": {"height": 0.8}}
    assert parse_override("map.center=[1.5, -2]") == {"map": {"center": [1.5, -2]}}
    cfg = load_build_map_config(overrides=merge(parse_override("pose.source=static"), parse_override("pose.height=1")))
    assert (cfg.pose.source, cfg.pose.height) == ("static", 1.0)
    assert cfg.map.center == load_build_map_config().map.center
    with pytest.raises(InputError, match=r"--set pose.height: expected key.path=value"):
        parse_override("pose.height")
    with pytest.raises(InputError, match=r"\+ command line: fusion.gate: unknown key"):
        load_build_map_config(overrides=parse_override("fusion.gate=3"))


def test_merge_is_deep_and_does_not_mutate() -> None:
    base = {"a": {"b": 1, "c": 2}, "d": [1]}
    out = merge(base, {"a": {"c": 3}, "d": [2]})
    assert out == {"a": {"b": 1, "c": 3}, "d": [2]}
    assert base == {"a": {"b": 1, "c": 2}, "d": [1]}
