"""Identification on the agent's own channel: the open-loop decaying-sine run, then the fit.

The experiment (thesis sec. 2.3) is a decaying sine ``offset + A exp(-t/decay) sin(2 pi f t -
pi/2)`` (true Hz, :func:`sim.signals.decaying_sine`), played by the control loop in mode
``identifying`` through the DAQ backend, one sample per tick; the loop records what was
really written and read. The fit (:mod:`actuator_agent.model.identify`) runs afterwards in a thread
while the channel sits at 0 V; the record (CSV) and the model (JSON with provenance) are
stored side by side in the model directory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from actuator_agent.daq.base import DaqReading
from actuator_agent.runtime.config import IdentifyConfig


def experiment_args(base: IdentifyConfig, args: dict) -> IdentifyConfig:
    """The configured experiment with a command's overrides (validated)."""
    names = {f.name for f in dataclasses.fields(IdentifyConfig)}
    unknown = sorted(set(args) - names)
    if unknown:
        raise ValueError(f"unknown identify args {unknown}; known: {sorted(names)}")
    kw = {}
    for k, v in args.items():
        if k in ("model", "input_kind"):
            if not isinstance(v, str):
                raise ValueError(f"{k} must be a string, got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{k} must be a finite number, got {v!r}")
        kw[k] = v
    cfg = dataclasses.replace(base, **kw)
    if not (0.0 < cfg.freq_hz <= 10.0 and 1.0 <= cfg.duration_s <= 3600.0 and cfg.decay_s > 0):
        raise ValueError("need 0 < freq_hz <= 10, 1 <= duration_s <= 3600, decay_s > 0")
    if not (cfg.offset_v - cfg.amplitude_v >= 0.0 and cfg.offset_v + cfg.amplitude_v <= 7.0):
        raise ValueError("offset_v +- amplitude_v must stay within 0..7 V")
    if cfg.model not in ("maxwell", "preisach", "prandtl-ishlinskii"):
        raise ValueError(
            f"model must be maxwell, preisach or prandtl-ishlinskii, got {cfg.model!r}"
        )
    if cfg.input_kind not in ("voltage", "temperature"):
        raise ValueError(f"input_kind must be voltage or temperature, got {cfg.input_kind!r}")
    return cfg


class DecayingSineExperiment:
    """An :class:`~actuator_agent.runtime.loop.OpenLoopSource`: the precomputed signal plus a recorder."""

    def __init__(self, cfg: IdentifyConfig, start_ns: int, period_s: float) -> None:
        from sim.signals import decaying_sine

        self.cfg = cfg
        self.start_ns = int(start_ns)
        self.period_s = float(period_s)
        n = max(round(cfg.duration_s / period_s), 1)
        t = np.arange(n) * period_s
        self.signal_v = decaying_sine(
            cfg.freq_hz, t, decay_s=cfg.decay_s, amplitude_v=cfg.amplitude_v, offset_v=cfg.offset_v
        )
        self._t = np.empty(n + 16)
        self._u = np.empty(n + 16)
        self._y = np.empty(n + 16)
        self.n = 0
        self.bad_samples = 0
        self.finished = False

    def voltage_at(self, t_ns: int) -> float | None:
        k = int((t_ns - self.start_ns) / (self.period_s * 1e9) + 1e-6)
        if k >= self.signal_v.shape[0]:
            self.finished = True
            return None
        return float(self.signal_v[max(k, 0)])

    def record(self, t_ns: int, voltage_v: float, reading: DaqReading) -> None:
        if not reading.ok:
            self.bad_samples += 1
            return
        if self.n >= self._t.shape[0]:
            return
        self._t[self.n] = (t_ns - self.start_ns) / 1e9
        self._u[self.n] = voltage_v
        self._y[self.n] = reading.tension_n
        self.n += 1

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._t[: self.n].copy(), self._u[: self.n].copy(), self._y[: self.n].copy()


#: compare's and ``sma-agent identify``'s focus mask (cli.identify.DEFAULT_FOCUS)
FOCUS = (0.05, 0.95)
#: a run whose tension moved less than this never left the dead band (N)
MIN_SPAN_N = 0.3


#: said when a run that never crossed the transformation ran behind a conservative observer
STATE_ENVIRONMENT_HINT = (
    "; the run was protected by a conservative observer ({note}), whose derate may have "
    "held the wire below its transformation: state the set's environment in its config "
    '([environment] convection = "vacuum" | "still-air" | "forced-air", '
    "ambient_c = [low, high]) and run the identification again"
)


def _require_transformation(rec: Any, observer_note: str = "") -> None:
    """ExcitationError (and no model) when the run never crossed the transformation: the
    tension stayed in its dead band (the set's losses are too high for this excitation, or
    a conservative observer derated it: then the error says how to state the environment)
    or never left its top (the lowest voltage already heats the wire past As)."""
    from actuator_agent.model.excitation import ExcitationError

    y = np.asarray(rec.tension_n)
    lo, hi = float(np.percentile(y, 0.5)), float(np.percentile(y, 99.5))
    if hi - lo < MIN_SPAN_N:
        u = np.asarray(rec.voltage_v)
        raise ExcitationError(
            f"the identification run never crossed the transformation (tension {lo:.2f}-"
            f"{hi:.2f} N over {float(u.min()):.2f}-{float(u.max()):.2f} V): either the "
            "excitation never reaches the dead band's end or its lowest voltage already "
            "heats the wire past it; no model written"
            + (STATE_ENVIRONMENT_HINT.format(note=observer_note) if observer_note else "")
        )


def fit_and_store(
    exp: DecayingSineExperiment, cfg: IdentifyConfig, out_dir: Path, provenance: dict[str, Any]
) -> tuple[Any, str, str]:
    """Fit the model to the recorded run, save record + model; returns (model, path, summary)."""
    from actuator_agent.model import identify
    from actuator_agent.model.records import Record

    t, u, y = exp.arrays()
    rec = Record.from_arrays(t, u, y, source="agent identification run")
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%S")
    base = f"{provenance.get('fleet', 'fleet')}-set{provenance.get('set_id', 0)}-{stamp}"
    csv_path = out_dir / f"{base}.csv"
    rec.save_csv(csv_path)
    _require_transformation(rec, str(provenance.get("observer_note", "")))
    # the focus mask sma-agent compare and sma-agent identify fit with
    result = identify.identify(
        [rec], cfg.model, input_kind=cfg.input_kind, options=identify.IdentifyOptions(focus=FOCUS)
    )
    model = result.model
    prov = dict(getattr(model, "provenance", {}) or {})
    prov.update(provenance)
    prov.update(
        record_file=str(csv_path),
        record_sha256=hashlib.sha256(csv_path.read_bytes()).hexdigest(),
        experiment=dataclasses.asdict(cfg),
        samples=exp.n,
        period_s=exp.period_s,
        fit_nrmse=float(result.fit_nrmse),
        created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )
    model.provenance = prov
    path = out_dir / f"{base}.json"
    model.save(path)
    summary = (
        f"{cfg.model}/{cfg.input_kind} from {exp.n} samples, fit NRMSE "
        f"{100 * result.fit_nrmse:.2f} % in {result.seconds:.1f} s -> {path}"
    )
    return model, str(path), summary
