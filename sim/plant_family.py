"""A family of plant variants over the ranges a lab or an orbit presents (issue 13).

Convection from vacuum (radiation only) to forced air, ambient 0-45 C, transformation
temperatures shifted by +-20 C, +-5 % on wire length and resistance. ``family()`` returns
named :class:`PlantParams`; ``write_family(dir)`` writes them as TOML plant files that
``sma-agent compare --plant FILE`` reads. The named corners are the ones each range's
extreme and a few combinations of them; they are deterministic (no random draw), so a
figure measured on one of them can be re-measured.
"""

from __future__ import annotations

from pathlib import Path

from sim.plant_params import PlantParams

_TRANSFORM = (
    "martensite_finish_c",
    "martensite_start_c",
    "austenite_start_c",
    "austenite_finish_c",
)


def shifted(p: PlantParams, delta_c: float) -> PlantParams:
    """The same set with all four transformation temperatures shifted by ``delta_c``."""
    return p.replace(**{k: getattr(p, k) + delta_c for k in _TRANSFORM})


def scaled(p: PlantParams, length: float = 1.0, resistance: float = 1.0) -> PlantParams:
    """The same set with the wire length and the resistivities scaled."""
    return p.replace(
        wire_length_m=p.wire_length_m * length,
        resistivity_martensite_ohm_m=p.resistivity_martensite_ohm_m * resistance,
        resistivity_austenite_ohm_m=p.resistivity_austenite_ohm_m * resistance,
    )


def family() -> dict[str, PlantParams]:
    """The named family (default first)."""
    d = PlantParams()
    return {
        "default": d,
        "vacuum": d.with_environment("vacuum"),
        "vacuum-cold": d.with_environment("vacuum").replace(ambient_c=0.0),
        "forced-air": d.with_environment("forced-air"),
        "forced-air-hot": d.with_environment("forced-air").replace(ambient_c=45.0),
        "breeze": d.replace(h_still_air_w_m2k=150.0),
        "ambient-0": d.replace(ambient_c=0.0),
        "ambient-45": d.replace(ambient_c=45.0),
        "transform+20": shifted(d, 20.0),
        "transform-20": shifted(d, -20.0),
        "long-resistive": scaled(d, 1.05, 1.05),
        "short-conductive": scaled(d, 0.95, 0.95),
        "hot-late": shifted(d.replace(ambient_c=45.0), 20.0),
    }


def write_family(directory: str | Path) -> list[Path]:
    """Write every family plant as ``<name>.toml`` into ``directory``; returns the paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, p in family().items():
        path = out / f"{name}.toml"
        path.write_text(f"# plant family member {name!r} (sim.plant_family)\n" + p.to_toml())
        paths.append(path)
    return paths
