"""graspnet_planar.tomlconfig: the mechanics the three configs share."""

from __future__ import annotations

import pytest

from graspnet_planar.errors import ConfigError
from graspnet_planar.tomlconfig import coerce_value, key_hint, parse_override, read_toml


def test_read_toml_names_the_file(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text("[a]\nb = 1\n")
    assert read_toml(good) == {"a": {"b": 1}}
    with pytest.raises(ConfigError, match=r"missing\.toml: benchmark config not found"):
        read_toml(tmp_path / "missing.toml", "benchmark config")
    bad = tmp_path / "bad.toml"
    bad.write_text("[a\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: invalid TOML"):
        read_toml(bad)


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        ("train.lr=0.001", ("train.lr", 0.001)),
        (" refine.enabled = true", ("refine.enabled", True)),
        ("data.cameras=['kinect']", ("data.cameras", ["kinect"])),
        ("model.name=ggcnn2", ("model.name", "ggcnn2")),  # a bare word stays a string
    ],
)
def test_parse_override(item, expected):
    assert parse_override(item) == expected


@pytest.mark.parametrize("item", ["no-equals", "=1"])
def test_parse_override_refuses_what_is_not_key_value(item):
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_override(item)


def test_key_hint():
    known = ["train.lr", "train.iterations", "data.scale"]
    assert key_hint("train.lrr", known) == "; did you mean 'train.lr'?"
    assert key_hint("zzz", known) == "; known keys: train.lr, train.iterations, data.scale"
    assert key_hint("zzz", known, list_known=False) == ""
    assert key_hint("lr", known, cutoff=0.9, match_last_part=True) == "; did you mean 'train.lr'?"


@pytest.mark.parametrize(
    ("value", "default", "expected"),
    [
        (True, False, True),
        (3, 1, 3),
        (3, 1.0, 3.0),
        ("a", "b", "a"),
        ([1, 2], (0.5, 0.5), (1.0, 2.0)),
        (["x"], ("y",), ("x",)),
        ({"any": 1}, None, {"any": 1}),
    ],
)
def test_coerce_value_takes_the_defaults_type(value, default, expected):
    out = coerce_value(value, default, "k")
    assert out == expected and type(out) is type(expected)


@pytest.mark.parametrize(
    ("value", "default", "message"),
    [
        (1, False, "expected true or false"),
        (1.5, 1, "expected an integer"),
        (True, 1, "expected an integer"),
        ("1", 1.0, "expected a number"),
        (1, "s", "expected a string"),
        (1.0, (1.0,), "expected a list"),
        ([True], (1.0,), "expected a list of numbers"),
    ],
)
def test_coerce_value_refuses_other_types(value, default, message):
    with pytest.raises(ConfigError, match=f"k: {message}"):
        coerce_value(value, default, "k")
