"""Film disturbances that change in time: hot spots (fixed or moving), an eclipse, lost authority.

The simulator's :class:`sim.membrane.Disturbance` is one static temperature field. On orbit
the thermal load moves with the sun angle and comes and goes with eclipses, and a set can
lose part of its authority without dying (a slipped clamp, a weakened wire: its actuator still
tracks its own gauge, but only a fraction of that tension reaches the film). A
:class:`DisturbanceSchedule` is a list of such events; :meth:`DisturbanceSchedule.at` gives
the state at one instant: a :class:`ThermalField` (a :class:`Disturbance` the membrane model
solves like any other) and the sets' authority (fraction of the gauge tension the film
carries, 1 = healthy).

Events (``kind``, times in s of simulated time, positions in m from the film centre):

- ``hot-spot``: ``delta_t_k``, ``center_m`` = [x, y], ``radius_m`` (Gaussian std), optional
  ``t_on_s`` / ``t_off_s`` (default: always on);
- ``moving-hot-spot``: as ``hot-spot`` plus ``velocity_m_per_s`` = [vx, vy]; the centre
  moves from ``center_m`` at ``t_on_s`` and reflects at ``bound_m`` (default 0.2 m) from the
  centre, so it stays on the film (a sun angle sweeping back and forth);
- ``eclipse``: a quadratic profile ``delta_t_k (1 - r^2 / (L/2)^2)`` whose amplitude ramps
  0 -> 1 over ``rise_s`` from ``t_on_s``, holds for ``hold_s`` and fades to 0 over ``fall_s``;
- ``authority``: ``set`` (id), ``fraction`` in (0, 1], from ``t_on_s`` (default 0) to
  ``t_off_s``.

A schedule file is TOML with ``[[event]]`` tables holding these keys, optional ``name`` and
``t0_epoch_s`` (schedule time 0 as epoch seconds; default: when the simulator starts), see
:func:`load_schedule`; or a CLI spec string (:func:`parse_schedule_spec`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim.membrane import Disturbance

__all__ = [
    "DisturbanceSchedule",
    "Event",
    "ThermalField",
    "load_schedule",
    "parse_schedule_spec",
    "random_schedule",
]

EVENT_KINDS = ("hot-spot", "moving-hot-spot", "eclipse", "authority")
_KEYS: dict[str, set[str]] = {
    "hot-spot": {"delta_t_k", "center_m", "radius_m", "t_on_s", "t_off_s"},
    "moving-hot-spot": {
        "delta_t_k",
        "center_m",
        "radius_m",
        "t_on_s",
        "t_off_s",
        "velocity_m_per_s",
        "bound_m",
    },
    "eclipse": {"delta_t_k", "t_on_s", "rise_s", "hold_s", "fall_s"},
    "authority": {"set", "fraction", "t_on_s", "t_off_s"},
}


@dataclass(frozen=True)
class ThermalField(Disturbance):
    """A sum of Gaussian hot spots ``(delta_t_k, x_m, y_m, radius_m)`` and a quadratic
    profile of amplitude ``quadratic_k`` (K): a :class:`Disturbance` the membrane solves."""

    spots: tuple[tuple[float, float, float, float], ...] = ()
    quadratic_k: float = 0.0
    label: str = "field"

    @property
    def name(self) -> str:
        base = self.label if (self.spots or self.quadratic_k) else "none"
        if self.dead_sets:
            base += "+dead-set:" + ",".join(str(i) for i in self.dead_sets)
        return base

    def temperature_k(self, x: np.ndarray, y: np.ndarray, side_m: float) -> np.ndarray:
        h = side_m / 2
        out = np.zeros_like(np.asarray(x, dtype=float))
        for dt, cx, cy, r in self.spots:
            out = out + dt * np.exp(-0.5 * ((x - cx) ** 2 + (y - cy) ** 2) / r**2)
        if self.quadratic_k:
            out = out + self.quadratic_k * (1.0 - (x * x + y * y) / (h * h))
        return out

    @property
    def is_zero(self) -> bool:
        return not any(s[0] for s in self.spots) and not self.quadratic_k


@dataclass(frozen=True)
class Event:
    """One scheduled disturbance (module doc); validated by :func:`make_event`."""

    kind: str
    delta_t_k: float = 0.0
    center_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.07
    velocity_m_per_s: tuple[float, float] = (0.0, 0.0)
    bound_m: float = 0.2
    t_on_s: float = 0.0
    t_off_s: float = math.inf
    rise_s: float = 10.0
    hold_s: float = 20.0
    fall_s: float = 10.0
    set: int = 0
    fraction: float = 1.0

    def active(self, t_s: float) -> bool:
        return self.t_on_s <= t_s < self.t_off_s

    def center_at(self, t_s: float) -> tuple[float, float]:
        """Centre of a (moving) hot spot at ``t_s``: straight motion, reflected at bound_m."""
        if self.kind != "moving-hot-spot":
            return self.center_m
        tau = max(0.0, t_s - self.t_on_s)
        out = []
        for c, v in zip(self.center_m, self.velocity_m_per_s, strict=True):
            b = self.bound_m
            p = c + v * tau + b  # in [0, 2b] when inside; reflect with period 4b
            p = p % (4 * b)
            out.append((p if p <= 2 * b else 4 * b - p) - b)
        return out[0], out[1]

    def eclipse_gain(self, t_s: float) -> float:
        """Eclipse amplitude factor in [0, 1] at ``t_s`` (ramp up, hold, ramp down)."""
        tau = t_s - self.t_on_s
        if tau < 0:
            return 0.0
        if tau < self.rise_s:
            return tau / self.rise_s
        tau -= self.rise_s
        if tau < self.hold_s:
            return 1.0
        tau -= self.hold_s
        return max(0.0, 1.0 - tau / self.fall_s) if self.fall_s > 0 else 0.0


def _num(where: str, v: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where} = {v!r}: must be a finite number")
    if positive and v <= 0:
        raise ValueError(f"{where} = {v!r}: must be > 0")
    if nonneg and v < 0:
        raise ValueError(f"{where} = {v!r}: must be >= 0")
    return float(v)


def _pair(where: str, v: Any) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ValueError(f"{where} = {v!r}: must be a pair [x, y]")
    return _num(f"{where}[0]", v[0]), _num(f"{where}[1]", v[1])


def make_event(raw: dict[str, Any], where: str = "event", n_sets: int = 20) -> Event:
    """Validate one event table (module doc) into an :class:`Event`; errors name the key."""
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: must be a table, got {type(raw).__name__}")
    kind = raw.get("kind")
    if kind not in EVENT_KINDS:
        raise ValueError(f"{where}.kind = {kind!r}: must be one of {', '.join(EVENT_KINDS)}")
    extra = set(raw) - _KEYS[kind] - {"kind"}
    if extra:
        raise ValueError(f"{where}: unknown key(s) {sorted(extra)} for kind {kind!r}")
    kw: dict[str, Any] = {"kind": kind}
    for k in ("delta_t_k",):
        if k in raw:
            kw[k] = _num(f"{where}.{k}", raw[k])
    for k in ("radius_m", "bound_m"):
        if k in raw:
            kw[k] = _num(f"{where}.{k}", raw[k], positive=True)
    for k in ("rise_s", "hold_s", "fall_s"):
        if k in raw:
            kw[k] = _num(f"{where}.{k}", raw[k], nonneg=True)
    for k in ("t_on_s",):
        if k in raw:
            kw[k] = _num(f"{where}.{k}", raw[k], nonneg=True)
    if "t_off_s" in raw:
        kw["t_off_s"] = _num(f"{where}.t_off_s", raw["t_off_s"], nonneg=True)
        if kw["t_off_s"] <= kw.get("t_on_s", 0.0):
            raise ValueError(f"{where}.t_off_s must be after t_on_s")
    for k in ("center_m", "velocity_m_per_s"):
        if k in raw:
            kw[k] = _pair(f"{where}.{k}", raw[k])
    if kind == "authority":
        sid = raw.get("set")
        if isinstance(sid, bool) or not isinstance(sid, int) or not 0 <= sid < n_sets:
            raise ValueError(f"{where}.set = {sid!r}: must be a set id in 0..{n_sets - 1}")
        fr = _num(f"{where}.fraction", raw.get("fraction"))
        if not 0.0 < fr <= 1.0:
            raise ValueError(f"{where}.fraction = {fr!r}: must be in (0, 1]")
        kw["set"], kw["fraction"] = sid, fr
    elif "delta_t_k" not in raw:
        raise ValueError(f"{where}: kind {kind!r} needs delta_t_k")
    if kind == "eclipse" and kw.get("rise_s", 10.0) + kw.get("fall_s", 10.0) <= 0:
        raise ValueError(f"{where}: an eclipse needs rise_s or fall_s > 0")
    ev = Event(**kw)
    if kind in ("hot-spot", "moving-hot-spot") and max(map(abs, ev.center_m)) > 0.25:
        raise ValueError(f"{where}.center_m = {list(ev.center_m)}: must lie on the film")
    return ev


@dataclass(frozen=True)
class DisturbanceSchedule:
    """The disturbances over time (module doc); :meth:`at` is the state at one instant."""

    events: tuple[Event, ...] = ()
    n_sets: int = 20
    name: str = "schedule"
    # schedule time 0 as epoch seconds (None: the simulator's start); lets a scenario script
    # start events at a wall-clock moment by rewriting the file (the fleet reloads it)
    t0_epoch_s: float | None = None

    def time_of(self, t_ns: int, t_sim_s: float) -> float:
        """Schedule time (s) of a sample taken at epoch ``t_ns`` / simulator time ``t_sim_s``."""
        return t_ns * 1e-9 - self.t0_epoch_s if self.t0_epoch_s is not None else t_sim_s

    def thermal_at(self, t_s: float) -> ThermalField:
        spots: list[tuple[float, float, float, float]] = []
        quad = 0.0
        for ev in self.events:
            if not ev.active(t_s):
                continue
            if ev.kind in ("hot-spot", "moving-hot-spot"):
                cx, cy = ev.center_at(t_s)
                spots.append((ev.delta_t_k, cx, cy, ev.radius_m))
            elif ev.kind == "eclipse":
                quad += ev.delta_t_k * ev.eclipse_gain(t_s)
        return ThermalField(spots=tuple(spots), quadratic_k=quad, label=self.name)

    def authority_at(self, t_s: float) -> np.ndarray:
        a = np.ones(self.n_sets)
        for ev in self.events:
            if ev.kind == "authority" and ev.active(t_s):
                a[ev.set] *= ev.fraction
        return a

    def at(self, t_s: float) -> tuple[ThermalField, np.ndarray]:
        """The temperature field and the sets' authority at ``t_s``."""
        return self.thermal_at(t_s), self.authority_at(t_s)

    def describe(self) -> list[dict[str, Any]]:
        out = []
        for ev in self.events:
            d = {k: v for k, v in ev.__dict__.items() if v != getattr(Event, k, None)}
            d["kind"] = ev.kind
            out.append(d)
        return out


def schedule_from_tables(
    tables: list[Any], n_sets: int = 20, name: str = "schedule", where: str = "event"
) -> DisturbanceSchedule:
    if not isinstance(tables, list):
        raise ValueError(f"{where}: must be a list of tables")
    evs = tuple(make_event(t, f"{where}[{i}]", n_sets) for i, t in enumerate(tables))
    return DisturbanceSchedule(events=evs, n_sets=n_sets, name=name)


def load_schedule(path: str | Path, n_sets: int = 20) -> DisturbanceSchedule:
    """A schedule file: TOML with ``[[event]]`` tables (module doc) and optional ``name``."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"disturbance schedule {p}: {e}") from None
    extra = set(data) - {"event", "name", "t0_epoch_s"}
    if extra:
        raise ValueError(f"disturbance schedule {p}: unknown key(s) {sorted(extra)}")
    name = data.get("name", p.stem)
    if not isinstance(name, str):
        raise ValueError(f"disturbance schedule {p}: name must be a string")
    sch = schedule_from_tables(data.get("event", []), n_sets, name, where=f"{p}: event")
    if "t0_epoch_s" in data:
        t0 = _num(f"{p}: t0_epoch_s", data["t0_epoch_s"], nonneg=True)
        sch = DisturbanceSchedule(sch.events, sch.n_sets, sch.name, t0)
    return sch


def parse_schedule_spec(spec: str, n_sets: int = 20) -> DisturbanceSchedule:
    """A CLI spec: events joined with ``;``, each ``kind,key=value,...`` (pairs as ``x:y``).

    Example: ``moving-hot-spot,delta_t_k=25,center_m=-0.2:0.05,velocity_m_per_s=0.00083:0;
    authority,set=7,fraction=0.5``. A path to a ``.toml`` file loads that file instead.
    """
    if spec.endswith(".toml"):
        return load_schedule(spec, n_sets)
    tables = []
    for i, part in enumerate(s for s in spec.split(";") if s.strip()):
        items = [x.strip() for x in part.split(",")]
        t: dict[str, Any] = {"kind": items[0]}
        for it in items[1:]:
            if "=" not in it:
                raise ValueError(f"disturbance spec event {i}: {it!r} is not key=value")
            k, v = it.split("=", 1)
            try:
                if ":" in v:
                    t[k] = [float(x) for x in v.split(":")]
                elif k == "set":
                    t[k] = int(v)
                else:
                    t[k] = float(v)
            except ValueError:
                raise ValueError(f"disturbance spec event {i}: {k}={v!r} is not a number") from None
        tables.append(t)
    return schedule_from_tables(tables, n_sets, name="cli", where="disturbance spec event")


@dataclass
class CaseFamily:
    """Parameters of :func:`random_schedule` (ranges the random cases are drawn from)."""

    delta_t_k: tuple[float, float] = (10.0, 30.0)
    radius_m: tuple[float, float] = (0.05, 0.10)
    center_max_m: float = 0.15
    fraction: tuple[float, float] = (0.4, 0.8)
    kinds: tuple[str, ...] = field(default=("hot-spot", "eclipse", "authority", "two-spots"))


def random_schedule(seed: int, n_sets: int = 20, family: CaseFamily | None = None):
    """A random disturbance case (the loop is not told it): one of the family's kinds with
    random place, strength and size; constant in time from t = 0 except the eclipse, which
    rises over 10 s and holds."""
    fam = family or CaseFamily()
    rng = np.random.default_rng(seed)
    kind = fam.kinds[int(rng.integers(len(fam.kinds)))]

    def spot() -> dict[str, Any]:
        return {
            "kind": "hot-spot",
            "delta_t_k": float(rng.uniform(*fam.delta_t_k)),
            "center_m": [float(x) for x in rng.uniform(-fam.center_max_m, fam.center_max_m, 2)],
            "radius_m": float(rng.uniform(*fam.radius_m)),
        }

    if kind == "hot-spot":
        tables = [spot()]
    elif kind == "two-spots":
        tables = [spot(), spot()]
    elif kind == "eclipse":
        dt = float(rng.uniform(*fam.delta_t_k)) * float(rng.choice([-1.0, 1.0]))
        tables = [{"kind": "eclipse", "delta_t_k": dt, "rise_s": 10.0, "hold_s": 1e6}]
    elif kind == "authority":
        tables = [
            {
                "kind": "authority",
                "set": int(rng.integers(n_sets)),
                "fraction": float(rng.uniform(*fam.fraction)),
            }
        ]
    else:
        raise ValueError(f"unknown case kind {kind!r}")
    return schedule_from_tables(tables, n_sets, name=f"random-{seed}-{kind}")
