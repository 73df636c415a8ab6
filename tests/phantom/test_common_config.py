"""The config machinery: types, ranges, unknown keys, nesting, and the one-line messages."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from phantom.common.config import (
    ConfigError,
    from_table,
    load_section,
    load_toml,
    param,
    repo_root,
    resolve_preset,
    to_dict,
    validate,
)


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
        # TOML has inf and nan literals: "> 0" would let inf through, and nan compares false with everything.
        ({"inner": {"radius_mm": float("inf")}}, "a.toml: key 'inner.radius_mm' = inf must be a finite number"),
        ({"span_mm": [0.0, float("nan")]}, "a.toml: key 'span_mm' = nan must be a finite number"),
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
    for value in (float("inf"), float("nan")):  # built in Python, not read from TOML
        with pytest.raises(ConfigError, match=f"'radius_mm' = {value} is out of range"):
            Inner(radius_mm=value)
    with pytest.raises(ConfigError, match=r"\[outer\] must be a table, got \[\{'count': 2\}\]"):
        from_table(Outer, [{"count": 2}], source="a.toml", section="outer")  # [[outer]]: a list of tables


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"count": "5"}, "key 'count' = '5' must be an integer"),
        ({"count": 5.7}, "key 'count' = 5.7 must be an integer"),
        ({"count": True}, "key 'count' = True must be an integer"),
        ({"flag": "no"}, "key 'flag' = 'no' must be true or false"),  # a true value: it would switch the flag on
        ({"span_mm": (0.0,)}, r"key 'span_mm' = \(0.0,\) must have 2 elements"),
        ({"span_mm": (0.0, "1")}, r"key 'span_mm' = \(0.0, '1'\) must be a number"),
        ({"span_mm": 1.0}, r"key 'span_mm' = 1.0 must be a list \(tuple\[float, float\]\)"),
        ({"inner": {"radius_mm": 2.0}}, r"key 'inner' = \{'radius_mm': 2.0\} must be of type Inner"),
    ],
)
def test_a_config_built_in_python_has_its_types_checked(kwargs: dict, message: str) -> None:
    """What from_table refuses in a TOML file is refused where the dataclass is built in Python too."""
    with pytest.raises(ConfigError, match=f"^{message}$"):
        Outer(**kwargs)


def test_numpy_scalars_and_lists_count_as_their_python_kind() -> None:
    import numpy as np

    built = Outer(count=np.int64(4), span_mm=[np.float32(0.5), 2], flag=np.bool_(True))
    assert built.count == 4 and built.flag
    with pytest.raises(ConfigError, match=r"'span_mm' = \[0.0, 200.0\] is out of range"):
        Outer(span_mm=[0.0, 200.0])  # a list's elements are range-checked as a tuple's
    # from_table (what with_overrides builds through) takes them too, and stores plain Python values
    table = {"count": np.int64(4), "span_mm": [np.float32(0.5), 2], "flag": np.bool_(True)}
    read = from_table(Outer, table, source="python")
    assert (read.count, read.span_mm, read.flag) == (4, (0.5, 2.0), True)
    assert (type(read.count), type(read.span_mm[0]), type(read.flag)) == (int, float, bool)
    with pytest.raises(ConfigError, match=r"^python: key 'count' = np.float64\(4.0\) must be an integer$"):
        from_table(Outer, {"count": np.float64(4.0)}, source="python")


def test_a_path_is_taken_for_a_string_key_from_python() -> None:
    from pathlib import Path

    @dataclass(frozen=True)
    class Named:
        path: str = ""

    assert from_table(Named, {"path": Path("/x/vgg.pth")}).path == "/x/vgg.pth"
    with pytest.raises(ConfigError, match="key 'path' = 3 must be a string"):
        from_table(Named, {"path": 3})


def test_check_flags_takes_bools_only() -> None:
    import numpy as np

    from phantom.common.config import check_flags

    check_flags({"overwrite": False, "progress": np.bool_(True)})
    with pytest.raises(ConfigError, match=r"^overwrite = 'no': allowed: True or False$"):
        check_flags({"overwrite": "no"})


def test_scene_tables_and_extents(tmp_path) -> None:
    from phantom.generate import load_phantom_config
    from phantom.scene_config import SlabConfig

    scene = tmp_path / "scene.toml"
    text = (repo_root() / "scenes" / "acrylic.toml").read_text()
    scene.write_text(text.replace("[materials]", "[material]"))
    with pytest.raises(ConfigError) as info:
        load_phantom_config(scene)
    assert str(info.value) == (
        f"{scene}: unknown table [material]; allowed tables: phantom, materials, lights, camera_model, variation"
    )
    with pytest.raises(ConfigError, match=r"key 'x_mm' = \(0.0, 0.0\) is an empty extent; allowed: first value <"):
        SlabConfig(x_mm=(0.0, 0.0))
    with pytest.raises(ConfigError, match="is a folder, not a TOML file"):
        load_toml(tmp_path)
    with pytest.raises(ConfigError, match=r"^5: allowed: a TOML file's path"):
        load_toml(5)
    with pytest.raises(ConfigError, match=r"^preset '': an empty name; allowed: a preset name or a TOML file's path"):
        resolve_preset("")  # Path("") is the working folder: it read as ".: is a folder"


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
