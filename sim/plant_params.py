"""Physical parameters of one simulated SMA actuator set (two NiTi wires + flexible beam + gauge).

One frozen dataclass, every field with unit, source and allowed range in its metadata, loadable
from / printable as TOML. The numba kernel does not see this object: ``sim.plant_kernel
.pack_params`` flattens it (plus derived constants) into a float64 array.

Calibration
-----------
The defaults stand in for the thesis' test bench (sec. 1.3, Table 1.1: 0.2 mm x 66 mm NiTi,
29 ohm/m, 660 mA max; eq. 2.16: 11 ohm voltage-to-current converter). Material and heat
transfer numbers are from the Dynalloy Flexinol technical data and the Liang-Rogers /
Elahinia actuator literature (DESIGN.md section 3). Choices that are ours, and why:

* Alloy: a narrow-hysteresis NiTiCu-type alloy (Ti-Ni-Cu with 5-10 at% Cu: thermal
  hysteresis Af - Ms about 10 K instead of about 26 K for binary 70 C Flexinol).
  Mf/Ms/As/Af = 60/70/70/80 C: the transformation sits where the 0-6 V sine at 1/15 Hz
  swings the wire (about 40-135 C), and the narrow loop keeps the hysteresis' share of the
  lag small. Standard 70 C Flexinol (42/52/68/78) in this same plant misses the lag band and
  gives a loop that is *wider* at 1/25 Hz than at 1/15 Hz (the cold half-cycle is too short
  to re-form martensite down at 42 C); other low-Mf alloys fail the same way (the alloy scan
  is in the README's results).
* transformation_strain 0.012: the *effective* oriented-martensite strain at the bench's low
  bias stress (15-160 MPa). 0.04 is the recoverable strain at full detwinning (above about
  170 MPa); with the beam in series it would ask for about 27 N, five times the 172 MPa
  (5.4 N/wire) limit. 0.012 puts the full-transformation tension near 10 N, in line with the
  0.5-12 N plans the team uses.
* beam_stiffness 1.2e4 N/m: with both wires (2 A E_A / L0 = 7.1e4 N/m) in series this
  gives a set stiffness of about 1.0e4 N/m, the figure the membrane model uses.
* h still air 80 W/m2K (Churchill-Chu for a 0.2 mm horizontal wire at 30-200 K excess:
  60-100), forced air 280 W/m2K (Hilpert, 1 m/s cross flow), vacuum: radiation only
  (emissivity 0.3, oxidised NiTi), giving a thermal time constant of about 3.4 s in still air.
* damage_temperature_c 200: sustained heating above about 200 C degrades the trained
  memory of NiTi actuator wire (Dynalloy warns against overheating; shape setting happens at
  400-500 C). Holding 7 V drives the wire to about 262 C in still air, so the plant reports
  "over_temperature"; the physics is not clamped.
* Thermal expansion lowers the tension (sigma = E (eps - eps_L xi - alpha (T - T0))), the
  opposite sign to the positive Liang-Rogers Theta sometimes quoted.

The bands the default plant must stay in are asserted in tests/test_plant.py; what
``sma-sim characterize --json`` gives for it, for a spread of sets, and the alloy scan behind
the transformation temperatures are in the README's results. The thesis' "2 s" lag is not
reached by any physical choice here: the first-order thermal lag alone is atan(w tau) / w at
tau of about 3.4 s, and latent heat adds to it.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from contract.errors import SmaError

ENVIRONMENTS = ("still-air", "forced-air", "vacuum")


class PlantParamsError(SmaError, ValueError):
    """A plant parameter file or value is invalid (message names file, key and value)."""


def _f(default: float, unit: str, lo: float, hi: float, doc: str) -> Any:
    return field(default=default, metadata={"unit": unit, "range": (lo, hi), "doc": doc})


#: manufacturing spread of a simulated set (``with_spread``; ``sma-sim fleet`` sets): +- this
#: fraction on length, resistance, convection and the transformation temperatures
SPREAD = 0.05


@dataclass(frozen=True)
class PlantParams:
    """Parameters of one SMA set; see the module docstring ('Calibration') for the choices."""

    # --- wire geometry (thesis Table 1.1) ---
    wire_diameter_m: float = _f(0.2e-3, "m", 1e-5, 1e-2, "wire diameter d0 (Table 1.1)")
    wire_length_m: float = _f(0.066, "m", 1e-3, 10.0, "undeformed wire length L0 (Table 1.1)")
    n_wires: int = field(
        default=2,
        metadata={
            "unit": "-",
            "range": (1, 16),
            "doc": "wires per set: mechanically parallel, electrically in series (sec. 1.3)",
        },
    )
    # --- thermal (Flexinol data; thesis eq. 2.1) ---
    density_kg_m3: float = _f(6450.0, "kg/m3", 1000.0, 20000.0, "NiTi density (Flexinol)")
    specific_heat_j_kgk: float = _f(837.0, "J/(kg K)", 100.0, 5000.0, "specific heat (Flexinol)")
    latent_heat_j_kg: float = _f(24200.0, "J/kg", 0.0, 1e6, "transformation latent heat (Flexinol)")
    ambient_c: float = _f(22.0, "C", -150.0, 100.0, "ambient temperature T0 (lab)")
    environment: str = field(
        default="still-air",
        metadata={
            "unit": "-",
            "range": ENVIRONMENTS,
            "doc": "still-air | forced-air | vacuum (vacuum: radiation only; thesis sec. 4)",
        },
    )
    h_still_air_w_m2k: float = _f(
        80.0, "W/(m2 K)", 0.0, 1e5, "convection coefficient, still air (Churchill-Chu: 60-100)"
    )
    h_forced_air_w_m2k: float = _f(
        280.0, "W/(m2 K)", 0.0, 1e5, "convection coefficient, forced air 1 m/s (Hilpert)"
    )
    emissivity: float = _f(0.3, "-", 0.0, 1.0, "wire surface emissivity (oxidised NiTi, assumed)")
    # --- electrical (thesis eq. 1.1 / 2.16; Flexinol resistivity) ---
    converter_ohm: float = _f(11.0, "ohm", 0.1, 1e4, "voltage-to-current converter R (eq. 2.16)")
    command_max_v: float = _f(
        10.0, "V", 0.0, 100.0, "converter input clamp (Ectron/NI +-10 V; negative -> 0 A)"
    )
    resistivity_martensite_ohm_m: float = _f(
        80e-8, "ohm m", 1e-9, 1e-4, "resistivity, martensite (Flexinol 80 uOhm cm)"
    )
    resistivity_austenite_ohm_m: float = _f(
        100e-8, "ohm m", 1e-9, 1e-4, "resistivity, austenite (Flexinol 100 uOhm cm)"
    )
    # --- phase transformation (Liang-Rogers cosine kinetics) ---
    martensite_finish_c: float = _f(60.0, "C", -100.0, 300.0, "Mf at zero stress (NiTiCu-type)")
    martensite_start_c: float = _f(70.0, "C", -100.0, 300.0, "Ms at zero stress (NiTiCu-type)")
    austenite_start_c: float = _f(70.0, "C", -100.0, 300.0, "As at zero stress (NiTiCu-type)")
    austenite_finish_c: float = _f(80.0, "C", -100.0, 300.0, "Af at zero stress (NiTiCu-type)")
    stress_coeff_pa_per_k: float = _f(
        10.3e6, "Pa/K", 1e5, 1e8, "C_A = C_M: stress shift of transformation temps (Liang-Rogers)"
    )
    youngs_austenite_pa: float = _f(75e9, "Pa", 1e9, 1e12, "E_A (Flexinol)")
    youngs_martensite_pa: float = _f(28e9, "Pa", 1e9, 1e12, "E_M (Flexinol)")
    transformation_strain: float = _f(
        0.012, "-", 0.0, 0.08, "effective recoverable strain eps_L at bias stress (see Calibration)"
    )
    thermal_expansion_austenite_per_k: float = _f(
        11e-6, "1/K", 0.0, 1e-4, "alpha_A, thermal expansion of austenite (Flexinol)"
    )
    thermal_expansion_martensite_per_k: float = _f(
        6.6e-6, "1/K", 0.0, 1e-4, "alpha_M, thermal expansion of martensite (Flexinol)"
    )
    # --- mechanics of the bench (sec. 1.3) ---
    beam_stiffness_n_per_m: float = _f(
        1.2e4, "N/m", 10.0, 1e8, "flexible beam stiffness in series with the wires"
    )
    pretension_n: float = _f(
        1.0, "N", 0.0, 50.0, "screw-set pre-tension at ambient, martensite (sec. 1.3)"
    )
    # --- safety ---
    damage_temperature_c: float = _f(
        200.0, "C", 0.0, 1000.0, "wire damage threshold -> 'over_temperature' fault"
    )
    # --- strain gauge + Ectron 563H amplifier + NI ADC ---
    calib_offset_v: float = _f(0.25, "V", -10.0, 10.0, "amplifier output at zero tension")
    calib_n_per_v: float = _f(2.0, "N/V", 1e-3, 1e4, "calibration: tension = (v - offset) * k")
    gauge_noise_v: float = _f(0.005, "V", 0.0, 1.0, "amplifier output noise, rms per sample")
    adc_range_v: float = _f(10.0, "V", 0.1, 100.0, "ADC input range +-(NI SCB-68: +-10 V)")
    adc_bits: int = field(
        default=16,
        metadata={"unit": "bit", "range": (4, 32), "doc": "ADC resolution (NI card: 16 bit)"},
    )
    # --- numerics ---
    dt_s: float = _f(1e-3, "s", 1e-6, 0.01, "fixed internal integration step")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _check_value(f, getattr(self, f.name), where="PlantParams")
        if not (self.martensite_finish_c < self.martensite_start_c):
            raise PlantParamsError(
                f"PlantParams: martensite_finish_c ({self.martensite_finish_c}) must be below "
                f"martensite_start_c ({self.martensite_start_c})"
            )
        if not (self.austenite_start_c < self.austenite_finish_c):
            raise PlantParamsError(
                f"PlantParams: austenite_start_c ({self.austenite_start_c}) must be below "
                f"austenite_finish_c ({self.austenite_finish_c})"
            )

    # ---- derived quantities used by the kernel and by people ----
    @property
    def h_w_m2k(self) -> float:
        """Convection coefficient of the selected environment (vacuum: 0, radiation only)."""
        return {
            "still-air": self.h_still_air_w_m2k,
            "forced-air": self.h_forced_air_w_m2k,
            "vacuum": 0.0,
        }[self.environment]

    @property
    def wire_resistance_ohm(self) -> tuple[float, float]:
        """(martensite, austenite) resistance of one wire."""
        area = math.pi * self.wire_diameter_m**2 / 4.0
        return (
            self.resistivity_martensite_ohm_m * self.wire_length_m / area,
            self.resistivity_austenite_ohm_m * self.wire_length_m / area,
        )

    def replace(self, **changes: Any) -> PlantParams:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def with_environment(self, environment: str) -> PlantParams:
        """The same set in another environment (still-air, forced-air, vacuum)."""
        return self.replace(environment=environment)

    def with_spread(self, seed: int, spread: float = SPREAD) -> PlantParams:
        """This set with manufacturing spread: uniform +-``spread`` on length, resistance, h and
        the transformation temperatures (one common factor for all four, in C, keeping their
        order). The same seed always gives the same set."""
        rng = np.random.default_rng(seed)
        k_len, k_res, k_h, k_temp = 1.0 + spread * rng.uniform(-1.0, 1.0, size=4)
        return self.replace(
            wire_length_m=self.wire_length_m * k_len,
            resistivity_martensite_ohm_m=self.resistivity_martensite_ohm_m * k_res,
            resistivity_austenite_ohm_m=self.resistivity_austenite_ohm_m * k_res,
            h_still_air_w_m2k=self.h_still_air_w_m2k * k_h,
            h_forced_air_w_m2k=self.h_forced_air_w_m2k * k_h,
            martensite_finish_c=self.martensite_finish_c * k_temp,
            martensite_start_c=self.martensite_start_c * k_temp,
            austenite_start_c=self.austenite_start_c * k_temp,
            austenite_finish_c=self.austenite_finish_c * k_temp,
        )

    # ---- TOML ----
    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields."""
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        """TOML text of all fields, each with a comment giving unit and source."""
        lines = [
            "# SMA set plant parameters (sim.plant_params.PlantParams).",
            "# Every key is optional in a file; missing keys keep these defaults.",
            "[plant]",
        ]
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, str):
                text = f'"{v}"'
            elif isinstance(v, int):
                text = str(v)
            else:
                text = repr(float(v))
            lines.append(f"{f.name} = {text}  # [{f.metadata['unit']}] {f.metadata['doc']}")
        return "\n".join(lines) + "\n"

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "plant parameters") -> PlantParams:
        """Build from a dict of field values; unknown keys, wrong types, out-of-range values and
        inconsistent temperature orders raise PlantParamsError naming ``where`` and the key."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in d.items():
            if key not in fields:
                raise PlantParamsError(
                    f"{where}: unknown key {key!r} (known: {', '.join(sorted(fields))})"
                )
            kwargs[key] = _coerce(fields[key], value, where)
        try:
            return cls(**kwargs)
        except PlantParamsError as e:
            raise PlantParamsError(f"{where}: {e}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> PlantParams:
        """Load a TOML file: keys at top level or under ``[plant]``."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise PlantParamsError(f"{path}: cannot read plant file: {e.strerror}") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise PlantParamsError(f"{path}: invalid TOML: {e}") from None
        if "plant" in data:
            extra = [k for k in data if k != "plant"]
            if extra:
                raise PlantParamsError(
                    f"{path}: unknown key {extra[0]!r} beside [plant] (put all keys in [plant])"
                )
            data = data["plant"]
            if not isinstance(data, dict):
                raise PlantParamsError(f"{path}: 'plant' must be a table")
        return cls.from_dict(data, where=str(path))


def _coerce(f: dataclasses.Field, value: Any, where: str) -> Any:
    """Type-check one value from a file (ints allowed for floats, not bools)."""
    if f.type in ("float", float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise PlantParamsError(
                f"{where}: key {f.name!r} must be a number [{f.metadata['unit']}], "
                f"got {type(value).__name__} {value!r}"
            )
        return float(value)
    if f.type in ("int", int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise PlantParamsError(
                f"{where}: key {f.name!r} must be an integer, got {type(value).__name__} {value!r}"
            )
        return value
    if not isinstance(value, str):
        raise PlantParamsError(
            f"{where}: key {f.name!r} must be a string, got {type(value).__name__} {value!r}"
        )
    return value


def _check_value(f: dataclasses.Field, value: Any, where: str) -> None:
    rng = f.metadata["range"]
    if isinstance(rng[0], str):
        if value not in rng:
            raise PlantParamsError(f"{where}: {f.name} = {value!r} not one of {', '.join(rng)}")
        return
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlantParamsError(f"{where}: {f.name} must be a number, got {value!r}")
    if not math.isfinite(value) or not (rng[0] <= value <= rng[1]):
        raise PlantParamsError(
            f"{where}: {f.name} = {value!r} out of range [{rng[0]}, {rng[1]}] {f.metadata['unit']}"
        )
