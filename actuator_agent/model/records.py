"""Input records for identification: CSV with ``t_s,voltage_v,tension_n[,temperature_c]``.

A record is one open-loop experiment sampled at a uniform period. Loading validates it and
fails with a :class:`RecordError` that names the file and the problem (missing column, bad
number, NaN, non-monotonic time, too short, constant input, irregular sampling). Slightly
irregular sampling (timestamps from a software-timed loop) is resampled onto a uniform grid
by linear interpolation; gaps are an error, because interpolation would invent data.
Lines starting with ``#`` are comments; extra columns are ignored.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contract.errors import SmaError

REQUIRED = ("t_s", "voltage_v", "tension_n")
OPTIONAL = ("temperature_c",)
MIN_SAMPLES = 50
UNIFORM_RTOL = 1e-3  # relative period jitter accepted as uniform
MAX_GAP_PERIODS = 5.0  # a step longer than this many median periods is a gap -> error


class RecordError(SmaError, ValueError):
    """A record that cannot be used, with the file and the reason in the message."""


@dataclass
class Record:
    """One uniformly sampled experiment."""

    t_s: np.ndarray
    voltage_v: np.ndarray
    tension_n: np.ndarray
    temperature_c: np.ndarray | None = None
    source: str = "<memory>"
    resampled: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def period_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])

    @property
    def n(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    @classmethod
    def from_arrays(
        cls,
        t_s: np.ndarray,
        voltage_v: np.ndarray,
        tension_n: np.ndarray,
        temperature_c: np.ndarray | None = None,
        source: str = "<memory>",
        resample: bool = True,
    ) -> Record:
        """Validate arrays (same checks as a file) and build a uniform record."""
        cols = {
            "t_s": np.asarray(t_s, dtype=np.float64),
            "voltage_v": np.asarray(voltage_v, dtype=np.float64),
            "tension_n": np.asarray(tension_n, dtype=np.float64),
        }
        if temperature_c is not None:
            cols["temperature_c"] = np.asarray(temperature_c, dtype=np.float64)
        return _validate(cols, source, resample)

    def save_csv(self, path: str | Path) -> None:
        """Write the record as CSV (``%.9g``), with temperature when present."""
        names = list(REQUIRED)
        arrays = [self.t_s, self.voltage_v, self.tension_n]
        if self.temperature_c is not None:
            names.append("temperature_c")
            arrays.append(self.temperature_c)
        data = np.column_stack(arrays)
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")


def _validate(cols: dict[str, np.ndarray], source: str, resample: bool) -> Record:
    n = None
    for name, a in cols.items():
        if a.ndim != 1:
            raise RecordError(f"{source}: column {name} must be one-dimensional")
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            raise RecordError(f"{source}: column {name} has {a.shape[0]} values, expected {n}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise RecordError(
                f"{source}: column {name} has {bad.size} non-finite value(s) (NaN/inf), "
                f"first at sample {int(bad[0])}"
            )
    assert n is not None
    if n < MIN_SAMPLES:
        raise RecordError(f"{source}: too short: {n} samples, need at least {MIN_SAMPLES}")
    t = cols["t_s"]
    dt = np.diff(t)
    nonmono = np.flatnonzero(dt <= 0)
    if nonmono.size:
        k = int(nonmono[0])
        raise RecordError(
            f"{source}: time is not strictly increasing at sample {k + 1} "
            f"(t_s {t[k]:.9g} -> {t[k + 1]:.9g})"
        )
    u = cols["voltage_v"]
    if float(np.ptp(u)) <= 1e-9 * max(1.0, float(np.max(np.abs(u)))):
        raise RecordError(
            f"{source}: voltage_v is constant ({u[0]:.6g} V): the record excites no hysteresis"
        )
    if float(np.ptp(cols["tension_n"])) == 0.0:
        raise RecordError(f"{source}: tension_n is constant: nothing to fit")
    period = float(np.median(dt))
    jitter = float(np.max(np.abs(dt - period))) / period
    notes: list[str] = []
    resampled = False
    if jitter > UNIFORM_RTOL:
        kmax = int(np.argmax(dt))
        if dt[kmax] > MAX_GAP_PERIODS * period:
            raise RecordError(
                f"{source}: gap in sampling: {dt[kmax]:.6g} s at t_s={t[kmax]:.9g} "
                f"(median period {period:.6g} s); split the record instead"
            )
        if not resample:
            raise RecordError(
                f"{source}: non-uniform sampling (period jitter {100 * jitter:.3g} %)"
            )
        n_new = math.floor((t[-1] - t[0]) / period + 1e-9) + 1
        t_new = t[0] + period * np.arange(n_new)
        cols = {k: (t_new if k == "t_s" else np.interp(t_new, t, v)) for k, v in cols.items()}
        notes.append(f"resampled to a uniform {period:.6g} s grid (jitter {100 * jitter:.3g} %)")
        resampled = True
    else:
        # uniform within tolerance: snap to the exact grid so period_s is exact
        cols["t_s"] = t[0] + period * np.arange(n)
    return Record(
        t_s=cols["t_s"],
        voltage_v=cols["voltage_v"],
        tension_n=cols["tension_n"],
        temperature_c=cols.get("temperature_c"),
        source=source,
        resampled=resampled,
        notes=notes,
    )


def load_record(path: str | Path, resample: bool = True) -> Record:
    """Read and validate one CSV record; :class:`RecordError` names the file and problem."""
    p = Path(path)
    src = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RecordError(f"{src}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise RecordError(f"{src}: cannot read: {e}") from None
    lines = [
        (k + 1, ln)
        for k, ln in enumerate(text.splitlines())
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise RecordError(f"{src}: empty file (expected a header {','.join(REQUIRED)})")
    header_line, header = lines[0]
    names = [h.strip() for h in next(csv.reader([header]))]
    missing = [c for c in REQUIRED if c not in names]
    if missing:
        raise RecordError(
            f"{src}: missing column(s) {', '.join(missing)} in header line {header_line} "
            f"(found: {', '.join(names) or 'nothing'}; need {','.join(REQUIRED)})"
        )
    wanted = [c for c in (*REQUIRED, *OPTIONAL) if c in names]
    idx = [names.index(c) for c in wanted]
    data = np.empty((len(lines) - 1, len(wanted)))
    for r, (lineno, ln) in enumerate(lines[1:]):
        fields = ln.split(",")
        if len(fields) < len(names):
            raise RecordError(
                f"{src}: line {lineno} has {len(fields)} field(s), header has {len(names)}"
            )
        for c, k in enumerate(idx):
            s = fields[k].strip()
            try:
                data[r, c] = float(s)
            except ValueError:
                raise RecordError(
                    f"{src}: line {lineno}, column {wanted[c]}: not a number: {s!r}"
                ) from None
    linenos = np.array([ln for ln, _ in lines[1:]])
    for c, name in enumerate(wanted):
        bad = np.flatnonzero(~np.isfinite(data[:, c]))
        if bad.size:
            raise RecordError(
                f"{src}: column {name} has {bad.size} non-finite value(s) (NaN/inf), "
                f"first at line {int(linenos[bad[0]])}"
            )
    cols = {c: data[:, k] for k, c in enumerate(wanted)}
    return _validate(cols, src, resample)


def load_records(paths: list[str] | tuple[str, ...]) -> list[Record]:
    """Load several records (the first bad one raises)."""
    return [load_record(p) for p in paths]
