"""Tests for onboard.core.schema: every error kind names file, key path and reason."""

import copy
import dataclasses
import enum
import json
import math
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.app.files import load, load_yaml_file
from onboard.core.schema import (
    ConfigError,
    build,
    deep_merge,
    integer,
    load_yaml_text,
    num,
    to_plain,
)

# --------------------------------------------------------------------------- test schemas


class Mode(enum.Enum):
    HOLD = "hold"
    AUTO = "auto"


class Level(enum.Enum):
    LOW = 1
    HIGH = 2


@dataclass(frozen=True)
class Heading:
    k1: float = num(gt=0, unit="1/s", doc="proportional gain")
    k2: float = num(0.5, min=0, max=10)
    limit_deg: float = num(30.0, lt=90, unit="deg")


@dataclass(frozen=True)
class Controller:
    heading: Heading
    rate_hz: int = integer(10, min=1, max=100, unit="Hz")
    mode: Mode = Mode.HOLD


@dataclass(frozen=True)
class Vessel:
    name: str
    mass_kg: float = num(gt=0, unit="kg")
    controller: Controller = Controller(Heading(k1=1.0))


@dataclass(frozen=True)
class Slot:
    bearing_deg: float = num(min=-180, max=180, unit="deg")
    range_m: float = num(10.0, gt=0, unit="m")


@dataclass(frozen=True)
class Boat:
    name: str
    slot: Slot
    enabled: bool = True
    kind: Literal["catamaran", "monohull"] = "catamaran"
    level: Level = Level.LOW


@dataclass(frozen=True)
class Fleet:
    boats: tuple[Boat, ...]
    waypoints: tuple[tuple[float, float], ...] = ()
    home: tuple[float, float] | None = None
    gains: dict[str, float] = field(default_factory=dict)
    timeout_s: float | None = num(None, gt=0, unit="s")
    ceiling_m: float = num(math.inf, allow_nonfinite=True)
    extra: Any = None


@dataclass(frozen=True)
class Box:
    lo: float
    hi: float

    def __post_init__(self) -> None:
        if self.hi <= self.lo:
            raise ValueError(f"hi: must exceed lo ({self.lo})")
        if self.hi - self.lo > 100:
            raise ValueError("span: box is wider than 100")  # 'span' is not a field


@dataclass(frozen=True)
class Area:
    boxes: tuple[Box, ...]


SRC = "f.yaml"
# The first text draw on a fresh machine builds Hypothesis's unicode tables: not our slowness.
relaxed = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


def fails(cls: type[Any], data: Any, key: str, *fragments: str) -> ConfigError:
    """Build must fail at ``key`` with all ``fragments`` in the reason and a one-line message."""
    with pytest.raises(ConfigError) as info:
        build(cls, data, SRC)
    err = info.value
    assert (err.source, err.key) == (SRC, key), str(err)
    for fragment in fragments:
        assert fragment in err.reason, str(err)
    text = str(err)
    assert "\n" not in text
    assert text == (f"{SRC}: {key}: {err.reason}" if key else f"{SRC}: {err.reason}")
    return err


def vessel(**heading: Any) -> dict[str, Any]:
    return {"name": "v1", "mass_kg": 80, "controller": {"heading": {"k1": 1.0, **heading}}}


def fleet(**slot: Any) -> dict[str, Any]:
    boats: list[dict[str, Any]] = [
        {"name": f"b{i}", "slot": {"bearing_deg": 10.0 * i}} for i in range(3)
    ]
    boats[2]["slot"].update(slot)
    return {"boats": boats}


# --------------------------------------------------------------------------- successful builds


def test_nested_build_with_defaults_and_conversions() -> None:
    data = {
        "boats": [
            {"name": "a", "slot": {"bearing_deg": -90, "range_m": 5}},
            {"name": "b", "slot": {"bearing_deg": 90}, "enabled": False, "kind": "monohull"},
        ],
        "waypoints": [[0, 0], [10.5, -3]],
        "home": [1, 2],
        "gains": {"kp": 1, "ki": 0.25},
        "ceiling_m": float("inf"),
        "extra": {"anything": [1, "goes"]},
    }
    got = build(Fleet, data, SRC)
    assert got.boats[0] == Boat("a", Slot(-90.0, 5.0))
    assert got.boats[1] == Boat("b", Slot(90.0), enabled=False, kind="monohull")
    assert got.waypoints == ((0.0, 0.0), (10.5, -3.0))
    assert all(isinstance(x, float) for wp in got.waypoints for x in wp)
    assert got.home == (1.0, 2.0)
    assert got.gains == {"kp": 1.0, "ki": 0.25}
    assert got.timeout_s is None
    assert got.ceiling_m == math.inf
    assert got.extra == {"anything": [1, "goes"]}
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.home = None  # type: ignore[misc]


def test_enums_by_value_and_int_from_integral_float() -> None:
    got = build(Vessel, {**vessel(), "controller": {"heading": {"k1": 2}, "rate_hz": 20.0}}, SRC)
    assert got.controller.rate_hz == 20
    assert type(got.controller.rate_hz) is int
    assert got.controller.mode is Mode.HOLD
    assert build(Controller, {"heading": {"k1": 1}, "mode": "auto"}, SRC).mode is Mode.AUTO
    assert (
        build(Boat, {"name": "x", "slot": {"bearing_deg": 0}, "level": 2}, SRC).level is Level.HIGH
    )


def test_field_helpers_record_metadata() -> None:
    meta = {f.name: f.metadata for f in dataclasses.fields(Heading)}
    assert meta["k1"] == {"gt": 0, "unit": "1/s", "doc": "proportional gain"}
    assert meta["k2"] == {"min": 0, "max": 10}
    assert dict(next(f for f in dataclasses.fields(Fleet) if f.name == "ceiling_m").metadata) == {
        "allow_nonfinite": True
    }


def test_field_helper_rejects_default_outside_its_range() -> None:
    with pytest.raises(ValueError, match=r"default -1 must be >= 0"):
        integer(-1, min=0)
    with pytest.raises(ValueError, match=r"must be > 0 .*\[kg\]"):
        num(0.0, gt=0, unit="kg")


def test_key_prefix_argument() -> None:
    with pytest.raises(ConfigError) as info:
        build(Heading, {"k1": 0}, SRC, key="vessels[1].heading")
    assert info.value.key == "vessels[1].heading.k1"


# --------------------------------------------------------------------------- error kinds


def test_missing_required_key() -> None:
    fails(Vessel, {"name": "v"}, "mass_kg", "missing required key")
    fails(Fleet, {"boats": [{"name": "a", "slot": {}}]}, "boats[0].slot.bearing_deg", "missing")


def test_unknown_key_with_and_without_suggestion() -> None:
    err = fails(Vessel, vessel(kk1=3), "controller.heading.kk1", "unknown key")
    assert "did you mean 'k1'?" in err.reason
    err = fails(Vessel, {**vessel(), "zzzzzz": 1}, "zzzzzz", "unknown key")
    assert "did you mean" not in err.reason
    fails(Vessel, {**vessel(), 7: 1}, "['7']", "unknown key")


@pytest.mark.parametrize(
    ("data", "key", "fragment"),
    [
        (vessel(k1="abc"), "controller.heading.k1", "expected a number, got str 'abc'"),
        (vessel(k1=True), "controller.heading.k1", "expected a number, got bool true"),
        (vessel(k1=None), "controller.heading.k1", "expected a number, got null"),
        (vessel(k1=[1]), "controller.heading.k1", "expected a number, got list [1]"),
        ({**vessel(), "name": 5}, "name", "expected a string, got int 5"),
        ({**vessel(), "controller": "fast"}, "controller", "expected a mapping, got str 'fast'"),
        ({"name": "v", "mass_kg": 1, "controller": {"heading": {"k1": 1}, "rate_hz": True}},
         "controller.rate_hz", "expected an integer, got bool true"),
        ({"name": "v", "mass_kg": 1, "controller": {"heading": {"k1": 1}, "rate_hz": 2.5}},
         "controller.rate_hz", "expected an integer, got float 2.5"),
        ({"name": "v", "mass_kg": 1, "controller": {"heading": {"k1": 1}, "rate_hz": "9"}},
         "controller.rate_hz", "expected an integer, got str '9' (remove the quotes)"),
    ],
)  # fmt: skip
def test_wrong_scalar_types(data: dict[str, Any], key: str, fragment: str) -> None:
    fails(Vessel, data, key, fragment)


def test_wrong_types_in_containers_and_other_kinds() -> None:
    fails(Fleet, {"boats": {"a": 1}}, "boats", "expected a list, got mapping")
    fails(Fleet, {"boats": "abc"}, "boats", "expected a list, got str 'abc'")
    fails(Fleet, {"boats": [], "home": [1, 2, 3]}, "home", "expected a list of 2 items, got 3")
    fails(Fleet, {"boats": [], "waypoints": [[0, 0], [1]]}, "waypoints[1]", "of 2 items, got 1")
    bad_wp = {"boats": [], "waypoints": [[0, 0], [1, 1], [2, 2], [3, "x"]]}
    fails(Fleet, bad_wp, "waypoints[3][1]", "expected a number, got str 'x'")
    fails(Fleet, {"boats": [], "gains": [1]}, "gains", "expected a mapping, got list")
    fails(Fleet, {"boats": [], "gains": {"kp": "high"}}, "gains.kp", "expected a number")
    fails(Fleet, {"boats": [], "gains": {"k p": None}}, "gains['k p']", "got null")
    fails(Fleet, {"boats": [], "gains": {1: 2.0}}, "gains[1]", "expected a string key, got int 1")
    boat = {"name": "a", "slot": {"bearing_deg": 0}}
    fails(Boat, {**boat, "enabled": "yes"}, "enabled", "expected a boolean (true/false)")
    fails(Boat, {**boat, "enabled": 1}, "enabled", "expected a boolean", "got int 1")
    fails(Boat, {**boat, "level": True}, "level", "must be one of 1, 2, got bool true")
    fails(Controller, {"heading": {"k1": 1}, "mode": "Auto"}, "mode", "one of 'hold', 'auto'")
    fails(Boat, {**boat, "name": False}, "name", "quote it")


def test_literal_lists_allowed_values() -> None:
    boat = {"name": "a", "slot": {"bearing_deg": 0}, "kind": "trimaran"}
    fails(Boat, boat, "kind", "must be one of 'catamaran', 'monohull', got str 'trimaran'")


def test_nonfinite_rejected_unless_allowed() -> None:
    fails(Vessel, vessel(k1=float("nan")), "controller.heading.k1", "must be a finite number")
    fails(Vessel, vessel(k2=float("-inf")), "controller.heading.k2", "finite", "-inf")
    nan_ok = build(Fleet, {"boats": [], "ceiling_m": float("nan")}, SRC)
    assert math.isnan(nan_ok.ceiling_m)
    fails(Fleet, {"boats": [], "ceiling_m": 10**400}, "ceiling_m", "number too large")


def test_yaml_number_spelling_hints() -> None:
    data = load_yaml_text("name: v\nmass_kg: 1e3\n")  # PyYAML reads 1e3 as a string
    fails(Vessel, data, "mass_kg", "got str '1e3'", "write 1.0e+3")
    fails(Vessel, {**vessel(), "mass_kg": "inf"}, "mass_kg", ".inf")
    fails(Vessel, {**vessel(), "mass_kg": "12.5"}, "mass_kg", "remove the quotes")


@pytest.mark.parametrize(
    ("slot", "fragment"),
    [
        ({"bearing_deg": -181}, "must be >= -180 (got -181.0) [deg]"),
        ({"bearing_deg": 180.5}, "must be <= 180 (got 180.5) [deg]"),
        ({"bearing_deg": 0, "range_m": 0}, "must be > 0 (got 0.0) [m]"),
    ],
)
def test_range_checks_in_nested_list_paths(slot: dict[str, Any], fragment: str) -> None:
    key = "boats[2].slot." + ("range_m" if "range_m" in slot else "bearing_deg")
    fails(Fleet, fleet(**slot), key, fragment)


def test_range_checks_gt_lt_int_and_units() -> None:
    fails(Vessel, {**vessel(), "mass_kg": -3}, "mass_kg", "must be > 0 (got -3.0) [kg]")
    fails(Vessel, vessel(limit_deg=90), "controller.heading.limit_deg", "must be < 90 (got 90.0)")
    err = fails(Vessel, vessel(k2=11), "controller.heading.k2", "must be <= 10 (got 11.0)")
    assert "[" not in err.reason  # no unit declared, no unit shown
    data = {"heading": {"k1": 1}, "rate_hz": 0}
    fails(Controller, data, "rate_hz", "must be >= 1 (got 0) [Hz]")
    fails(Fleet, {"boats": [], "timeout_s": 0}, "timeout_s", "must be > 0 (got 0.0) [s]")


def test_post_init_value_error_is_wrapped_at_dataclass_path() -> None:
    area = {"boxes": [{"lo": 0, "hi": 1}, {"lo": 0, "hi": 500}]}
    err = fails(Area, area, "boxes[1]", "span: box is wider than 100")
    assert isinstance(err.__cause__, ValueError)


def test_post_init_value_error_with_field_prefix_points_at_field() -> None:
    area = {"boxes": [{"lo": 0, "hi": 1}, {"lo": 2, "hi": 1}]}
    err = fails(Area, area, "boxes[1].hi", "must exceed lo (2.0)")
    assert not err.reason.startswith("hi:")


def test_message_is_always_one_line() -> None:
    err = ConfigError("a.yaml", "x.y", "first line\nsecond line")
    assert str(err) == "a.yaml: x.y: first line second line"
    assert str(ConfigError("<string>", "", "bad")) == "<string>: bad"


def test_unsupported_annotations_are_programming_errors() -> None:
    @dataclass(frozen=True)
    class Bad:
        xs: list[int]

    @dataclass(frozen=True)
    class Bad2:
        x: int | str

    with pytest.raises(TypeError, match="unsupported annotation"):
        build(Bad, {"xs": [1]}, SRC)
    with pytest.raises(TypeError, match=r"only 'X \| None'"):
        build(Bad2, {"x": 1}, SRC)


FUTURE_SRC = """
from __future__ import annotations
import dataclasses
from typing import Optional, Tuple
from onboard.core.schema import num

@dataclasses.dataclass(frozen=True)
class Inner:
    x: float = num(gt=0)

@dataclasses.dataclass(frozen=True)
class Outer:
    inner: Inner
    tag: Optional[str] = None
    pts: Tuple[Tuple[float, float], ...] = ()
"""


def test_string_annotations_from_future_import(monkeypatch: pytest.MonkeyPatch) -> None:
    mod = types.ModuleType("_schema_future_fixture")
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    exec(FUTURE_SRC, mod.__dict__)
    got = build(mod.Outer, {"inner": {"x": 2}, "tag": "t", "pts": [[1, 2]]}, SRC)
    assert got == mod.Outer(mod.Inner(2.0), "t", ((1.0, 2.0),))
    assert build(mod.Outer, {"inner": {"x": 1}, "tag": None}, SRC).tag is None
    fails(mod.Outer, {"inner": {"x": 0}}, "inner.x", "must be > 0")
    fails(mod.Outer, {"inner": {"x": 1}, "tag": 3}, "tag", "expected a string")


# --------------------------------------------------------------------------- files


def test_load_yaml_file_and_load(tmp_path: Path) -> None:
    path = tmp_path / "vessel.yaml"
    path.write_text("name: v1\nmass_kg: 80\ncontroller:\n  heading: {k1: 1.5}\n")
    assert load_yaml_file(path)["controller"] == {"heading": {"k1": 1.5}}
    assert load(Vessel, str(path)).controller.heading.k1 == 1.5
    path.write_text("name: v1\nmass_kg: 80\ncontroller:\n  heading: {k1: -1}\n")
    with pytest.raises(ConfigError) as info:
        load(Vessel, path)
    assert str(info.value) == f"{path}: controller.heading.k1: must be > 0 (got -1.0) [1/s]"


def file_error(path: Path) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_yaml_file(path)
    assert info.value.source == str(path)
    assert info.value.key == ""
    assert str(info.value) == f"{path}: {info.value.reason}"
    return info.value


def test_missing_file(tmp_path: Path) -> None:
    assert file_error(tmp_path / "nope.yaml").reason == "file not found"


def test_unreadable_file(tmp_path: Path) -> None:
    assert "cannot read file" in file_error(tmp_path).reason  # a directory
    (tmp_path / "bin.yaml").write_bytes(b"a: \xff\xfe\n")
    assert "cannot read file" in file_error(tmp_path / "bin.yaml").reason


def test_yaml_syntax_error_has_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("a: 1\nb: [1, 2\nc: 3\n")
    err = file_error(path)
    assert err.reason.startswith("YAML syntax error at line 3, column 2:")
    path.write_text("a: 1\n  b: 2\n")
    assert "line 2" in file_error(path).reason


@pytest.mark.parametrize(("text", "got"), [("- 1\n- 2\n", "got list [1, 2]"), ("", "got null")])
def test_non_mapping_top_level(tmp_path: Path, text: str, got: str) -> None:
    path = tmp_path / "top.yaml"
    path.write_text(text)
    assert file_error(path).reason == f"expected a mapping at the top level, {got}"
    with pytest.raises(ConfigError, match=r"^<string>: expected a mapping"):
        load_yaml_text(text)


# --------------------------------------------------------------------------- deep_merge


def test_deep_merge_semantics_and_no_mutation() -> None:
    base = {"a": 1, "ctl": {"k1": 1.0, "k2": 2.0, "sub": {"x": 1}}, "wps": [[0, 0], [1, 1]]}
    override = {"ctl": {"k2": 5.0, "sub": {"y": 2}}, "wps": [[9, 9]], "new": {"n": 1}, "a": None}
    base_before, override_before = copy.deepcopy(base), copy.deepcopy(override)
    merged = deep_merge(base, override)
    assert merged == {
        "a": None,
        "ctl": {"k1": 1.0, "k2": 5.0, "sub": {"x": 1, "y": 2}},
        "wps": [[9, 9]],
        "new": {"n": 1},
    }
    assert (base, override) == (base_before, override_before)
    merged["ctl"]["sub"]["x"] = 99
    merged["wps"][0].append(7)
    merged["new"]["n"] = 2
    assert (base, override) == (base_before, override_before)
    # a mapping replaces a scalar and vice versa
    assert deep_merge({"a": 1}, {"a": {"b": 2}}) == {"a": {"b": 2}}
    assert deep_merge({"a": {"b": 2}}, {"a": 3}) == {"a": 3}


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3)
    ),
    max_leaves=10,
)
json_maps = st.dictionaries(st.sampled_from("abcd"), json_values, max_size=4)


@relaxed
@given(json_maps, json_maps)
def test_deep_merge_properties(base: dict[str, Any], override: dict[str, Any]) -> None:
    before = copy.deepcopy((base, override))
    merged = deep_merge(base, override)
    assert (base, override) == before
    assert set(merged) == set(base) | set(override)
    for k, v in override.items():
        if not (isinstance(v, dict) and isinstance(base.get(k), dict)):
            assert merged[k] == v
    assert deep_merge(base, {}) == base
    assert deep_merge({}, override) == override


# --------------------------------------------------------------------------- to_plain


def test_to_plain_is_json_serialisable_and_round_trips() -> None:
    f = build(Fleet, {"boats": [{"name": "a", "slot": {"bearing_deg": 1}, "level": 2}]}, SRC)
    plain = to_plain(f)
    assert plain["boats"][0] == {
        "name": "a",
        "slot": {"bearing_deg": 1.0, "range_m": 10.0},
        "enabled": True,
        "kind": "catamaran",
        "level": 2,
    }
    assert json.loads(json.dumps(plain)) == plain | {"ceiling_m": math.inf}
    assert build(Fleet, plain, SRC) == f
    with pytest.raises(TypeError, match="cannot convert set"):
        to_plain({"x": {1, 2}})


finite = st.floats(allow_nan=False, allow_infinity=False)
# Any text a config string may hold: no lone surrogates, and no NUL (refused, a ConfigError).
names = st.text(st.characters(exclude_categories=["Cs"], exclude_characters="\x00"), max_size=8)
slots = st.builds(
    Slot,
    bearing_deg=st.floats(-180, 180),
    range_m=st.floats(0, exclude_min=True, allow_infinity=False),
)
boats = st.builds(
    Boat,
    name=names,
    slot=slots,
    enabled=st.booleans(),
    kind=st.sampled_from(["catamaran", "monohull"]),
    level=st.sampled_from(Level),
)
fleets = st.builds(
    Fleet,
    boats=st.lists(boats, max_size=3).map(tuple),
    waypoints=st.lists(st.tuples(finite, finite), max_size=4).map(tuple),
    home=st.none() | st.tuples(finite, finite),
    gains=st.dictionaries(names, finite, max_size=3),
    timeout_s=st.none() | st.floats(0, exclude_min=True, allow_infinity=False),
    ceiling_m=st.floats(allow_nan=False),
    extra=json_values,
)


@relaxed
@given(fleets)
def test_to_plain_round_trip_property(f: Fleet) -> None:
    assert build(Fleet, to_plain(f), SRC) == f
    via_yaml = yaml.safe_load(yaml.safe_dump(to_plain(f)))
    assert build(Fleet, via_yaml, SRC) == f


boat_maps = st.fixed_dictionaries(
    {"name": json_values, "slot": json_values | st.just({"bearing_deg": 0})},
    optional={"enabled": json_values, "kind": json_values, "level": json_values, "nme": finite},
)


@relaxed
@given(
    st.fixed_dictionaries(
        {"boats": st.lists(boat_maps, max_size=2) | json_values},
        optional={k: json_values | finite for k in ("waypoints", "home", "gains", "timeout_s")},
    )
)
def test_arbitrary_data_only_ever_raises_config_error(data: dict[str, Any]) -> None:
    try:
        build(Fleet, data, SRC)
    except ConfigError as err:
        assert str(err).startswith(f"{SRC}: ")
        assert "\n" not in str(err)
        assert err.reason


def test_a_nul_character_in_a_string_is_a_config_error() -> None:
    """Found by the scenario loader's fuzzing: `vessel: "\\0"` reached the file system, whose
    ValueError (embedded null byte) escaped the loader."""

    @dataclass(frozen=True)
    class Named:
        vessel: str

    with pytest.raises(ConfigError, match="vessel: a string with a NUL character"):
        build(Named, {"vessel": "\x00"}, "f.yaml")
    assert build(Named, {"vessel": "v.yaml"}, "f.yaml").vessel == "v.yaml"
