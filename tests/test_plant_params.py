"""PlantParams: TOML round trip, clear errors for bad files, manufacturing spread."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from sim.plant_params import PlantParams, PlantParamsError


def test_toml_round_trip_defaults(tmp_path: Path) -> None:
    f = tmp_path / "plant.toml"
    f.write_text(PlantParams().to_toml())
    assert PlantParams.from_toml(f) == PlantParams()


def test_toml_round_trip_modified(tmp_path: Path) -> None:
    p = PlantParams().with_spread(3).replace(environment="vacuum", n_wires=3, pretension_n=2.5)
    f = tmp_path / "plant.toml"
    f.write_text(p.to_toml())
    assert PlantParams.from_toml(f) == p


def test_every_field_documented_with_unit() -> None:
    text = PlantParams().to_toml()
    data = tomllib.loads(text)["plant"]
    assert set(data) == {f.name for f in dataclasses.fields(PlantParams)}
    for f in dataclasses.fields(PlantParams):
        assert f.metadata["unit"] and len(f.metadata["doc"]) > 10, f.name


def test_partial_file_and_top_level_keys(tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text("pretension_n = 2\nenvironment = 'forced-air'\n")
    p = PlantParams.from_toml(f)
    assert p.pretension_n == 2.0 and isinstance(p.pretension_n, float)
    assert p.environment == "forced-air"
    assert p.h_w_m2k == p.h_forced_air_w_m2k


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("[plant]\nbogus_key = 1\n", ["unknown key", "bogus_key"]),
        ("[plant]\nwire_length_m = 'long'\n", ["wire_length_m", "must be a number"]),
        ("[plant]\nwire_length_m = true\n", ["wire_length_m", "must be a number"]),
        ("[plant]\nn_wires = 2.5\n", ["n_wires", "integer"]),
        ("[plant]\nwire_length_m = -1.0\n", ["wire_length_m", "out of range"]),
        ("[plant]\nemissivity = 1.5\n", ["emissivity", "out of range"]),
        ("[plant]\nenvironment = 'underwater'\n", ["environment", "underwater"]),
        ("[plant]\nenvironment = 3\n", ["environment", "string"]),
        ("[plant]\naustenite_start_c = 90.0\n", ["austenite_start_c", "below"]),
        ("[plant]\nmartensite_finish_c = 75.0\n", ["martensite_finish_c", "below"]),
        ("[plant\nx = 1\n", ["invalid TOML"]),
        ("[plant]\n[other]\n", ["other"]),
        ("plant = 3\n", ["table"]),
    ],
)
def test_bad_toml_errors_name_file_and_key(tmp_path: Path, text: str, needles: list[str]) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(PlantParamsError) as e:
        PlantParams.from_toml(f)
    msg = str(e.value)
    assert str(f) in msg
    for n in needles:
        assert n in msg


def test_missing_file_error(tmp_path: Path) -> None:
    with pytest.raises(PlantParamsError, match="cannot read"):
        PlantParams.from_toml(tmp_path / "nope.toml")


def test_constructor_validates() -> None:
    with pytest.raises(PlantParamsError, match="dt_s"):
        PlantParams(dt_s=0.0)
    with pytest.raises(PlantParamsError, match="nan"):
        PlantParams(h_still_air_w_m2k=float("nan"))


def test_with_spread_is_seeded_and_bounded() -> None:
    base = PlantParams()
    a, b, c = base.with_spread(1), base.with_spread(1), base.with_spread(2)
    assert a == b and a != c
    for name in (
        "wire_length_m",
        "resistivity_martensite_ohm_m",
        "resistivity_austenite_ohm_m",
        "h_still_air_w_m2k",
        "austenite_start_c",
        "martensite_finish_c",
    ):
        ratio = getattr(a, name) / getattr(base, name)
        assert 0.95 <= ratio <= 1.05 and ratio != 1.0, name
    # one alloy factor for all four temperatures keeps their order and ratios
    k = a.austenite_finish_c / base.austenite_finish_c
    assert a.martensite_finish_c / base.martensite_finish_c == pytest.approx(k)
    # untouched
    assert a.youngs_austenite_pa == base.youngs_austenite_pa
    spread = {round(base.with_spread(s).wire_length_m / base.wire_length_m, 4) for s in range(50)}
    assert min(spread) < 0.97 and max(spread) > 1.03
