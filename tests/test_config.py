"""Typed configs: strict keys and types, overrides, inheritance."""

from dataclasses import dataclass, field

import pytest

from stp.config import ConfigError, from_dict, load_config


@dataclass
class Inner:
    rate: float = 0.1
    name: str = "a"


@dataclass
class Outer:
    inner: Inner = field(default_factory=Inner)
    items: list[Inner] = field(default_factory=list)
    by_name: dict[str, Inner] = field(default_factory=dict)
    maybe: Inner | None = None
    size: int = 3
    pair: tuple[int, int] = (1, 2)


def test_unknown_keys_are_named_with_their_path():
    with pytest.raises(ConfigError, match=r"unknown key\(s\) inner.rte"):
        from_dict(Outer, {"inner": {"rte": 1.0}})
    with pytest.raises(ConfigError, match=r"items\[1\].nme"):
        from_dict(Outer, {"items": [{"name": "x"}, {"nme": "y"}]})
    with pytest.raises(ConfigError, match=r"by_name.b.bad"):
        from_dict(Outer, {"by_name": {"a": {"rate": 1.0}, "b": {"bad": 1}}})
    with pytest.raises(ConfigError, match=r"maybe.oops"):
        from_dict(Outer, {"maybe": {"oops": 1}})
    config = from_dict(Outer, {"by_name": {"a": {"rate": 2.0}}, "maybe": {"name": "m"}, "pair": [3, 4]})
    assert config.by_name["a"].rate == 2.0 and config.maybe.name == "m" and config.pair == (3, 4)


def test_wrong_types_are_named():
    with pytest.raises(ConfigError, match=r"key 'size' has value 'big' of type str, expected int"):
        from_dict(Outer, {"size": "big"})


def test_yaml_inheritance_and_overrides(tmp_path):
    (tmp_path / "base.yaml").write_text("size: 5\ninner:\n  rate: 0.5\n  name: base\n")
    (tmp_path / "child.yaml").write_text("_base_: base.yaml\ninner:\n  name: child\n")
    config = load_config(Outer, tmp_path / "child.yaml", ["inner.rate=2e-3", "pair=[7, 8]"])
    assert (config.size, config.inner.rate, config.inner.name, config.pair) == (5, 2e-3, "child", (7, 8))
    with pytest.raises(ConfigError, match="not of the form"):
        load_config(Outer, tmp_path / "child.yaml", ["inner.rate"])
    with pytest.raises(ConfigError, match="not found"):
        load_config(Outer, tmp_path / "missing.yaml")
