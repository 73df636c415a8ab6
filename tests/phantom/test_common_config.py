"""The config machinery: types, ranges, unknown keys, nesting, and the one-line messages."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from phantom.common.config import ConfigError, from_table, load_section, param, to_dict, validate


@dataclass(frozen=True)
class Inner:
    radius_mm: float = param(1.0, gt=0.0, le=5.0, help="radius")
    kind: str = param("tube", choices=("tube", "box"))

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class Outer:
    count: int = param(3, ge=1, le=10)
    span_mm: tuple[float, float] = param((0.0, 1.0), ge=-100.0, le=100.0)
    flag: bool = False
    inner: Inner = field(default_factory=Inner)

    def __post_init__(self) -> None:
        validate(self)


def test_defaults_and_values() -> None:
    cfg = from_table(Outer, {"count": 4, "span_mm": [1, 2], "inner": {"radius_mm": 2}}, source="a.toml")
    assert cfg.count == 4
    assert cfg.span_mm == (1.0, 2.0)
    assert isinstance(cfg.span_mm[0], float)
    assert cfg.inner == Inner(radius_mm=2.0)
    assert to_dict(cfg) == {
        "count": 4,
        "span_mm": [1.0, 2.0],
        "flag": False,
        "inner": {"radius_mm": 2.0, "kind": "tube"},
    }


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"colour": 1}, "a.toml: unknown key 'colour'"),
        ({"count": 0}, "a.toml: key 'count' = 0 is out of range; allowed: >= 1 and <= 10"),
        ({"count": 2.5}, "a.toml: key 'count' = 2.5 must be an integer"),
        ({"flag": 1}, "a.toml: key 'flag' = 1 must be true or false"),
        ({"span_mm": [1.0]}, "a.toml: key 'span_mm' = [1.0] must have 2 elements"),
        ({"span_mm": [1.0, 200.0]}, "a.toml: key 'span_mm' = (1.0, 200.0) is out of range"),
        (
            {"inner": {"radius_mm": -1}},
            "a.toml: key 'inner.radius_mm' = -1.0 is out of range; allowed: > 0.0",
        ),
        (
            {"inner": {"kind": "cone"}},
            "a.toml: key 'inner.kind' = 'cone' is out of range; allowed: one of 'tube'",
        ),
        ({"inner": {"size": 1}}, "a.toml: unknown key 'inner.size'"),
        ({"inner": 3}, "a.toml: key 'inner' must be a table"),
    ],
)
def test_bad_values_name_file_key_value_and_range(table: dict, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        from_table(Outer, table, source="a.toml")
    text = str(info.value)
    assert text.startswith(message), text
    assert "\n" not in text


def test_direct_construction_is_validated() -> None:
    with pytest.raises(ConfigError, match="'radius_mm' = 9.0"):
        Inner(radius_mm=9.0)


def test_load_section_reads_file_and_reports_syntax(tmp_path) -> None:
    good = tmp_path / "good.toml"
    good.write_text("[outer]\ncount = 5\n")
    assert load_section(Outer, good, "outer").count == 5
    assert load_section(Outer, good, "absent") == Outer()
    bad = tmp_path / "bad.toml"
    bad.write_text("[outer\n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        load_section(Outer, bad, "outer")
    with pytest.raises(ConfigError, match="missing.toml: file not found"):
        load_section(Outer, tmp_path / "missing.toml", "outer")
