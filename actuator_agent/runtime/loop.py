"""The read -> update -> write loop of one set, at a fixed rate on an injected clock.

One tick: read the DAQ, decide by lifecycle mode, run the controller, write the output, hand a
:class:`TickRecord` to telemetry. Safety rules that live here, not in the callers:

- only ``active`` (closed loop) and ``identifying`` (open-loop experiment) write a non-zero
  voltage; every other mode writes 0 V every tick;
- a reading that is not ok (read error, stale, stuck, out of range) writes 0 V in the same tick
  and, when energised, goes to ``safe`` (or ``fault`` for fatal causes) with an event;
- a controller fault in ``safe_on_faults`` (e.g. ``bad_sensor``, an over-temperature estimate)
  does the same;
- telemetry and hooks never break control: their exceptions are caught and counted.

Timing: deadlines are ``start + k * period``. The lateness of each tick start is the jitter
sample; a tick that ends after its slot counts the skipped slots as missed deadlines and the
loop realigns to the next free slot (no burst of catch-up ticks).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from actuator_agent.clock import Clock
from actuator_agent.control.controller import ControlOutput
from actuator_agent.daq.base import DaqBackend, DaqReading
from actuator_agent.runtime.lifecycle import Failure, Lifecycle, Mode, Transition

# reading faults that mean the channel itself is gone (retrying will not help)
FATAL_READING_FAULTS = frozenset({"sim_over_temperature", "over_temperature_damage"})
DEFAULT_SAFE_ON_FAULTS = frozenset(
    {"bad_sensor", "bad_setpoint", "bad_command", "over_temperature", "internal_error"}
)


class ControllerLike(Protocol):
    """What the loop needs from actuator_agent.control.controller.Controller."""

    def reset(self) -> None: ...

    def update(self, setpoint_n: float, tension_n: float, armed: bool) -> ControlOutput: ...

    def held_for(self, actual_s: float, written_v: float | None = None) -> None: ...


class OpenLoopSource(Protocol):
    """An open-loop experiment (identification): a voltage per tick, None when finished."""

    def voltage_at(self, t_ns: int) -> float | None: ...

    def record(self, t_ns: int, voltage_v: float, reading: DaqReading) -> None: ...


EventSink = Callable[[str, str, str, dict], None]  # (kind, message, level, detail)


@dataclass
class LoopConfig:
    """Rate and safety policy of the loop."""

    rate_hz: float = 100.0
    jitter_window: int = 1 << 17  # tick lateness samples kept for percentiles
    safe_on_faults: frozenset[str] = DEFAULT_SAFE_ON_FAULTS
    identify_max_v: float = 6.5  # open-loop experiments never exceed this

    def validate(self) -> None:
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 1000.0):
            raise ValueError(f"loop rate_hz = {self.rate_hz!r} must be in (0, 1000] Hz")
        if self.jitter_window < 16:
            raise ValueError(f"jitter_window = {self.jitter_window} must be >= 16")

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)


@dataclass(slots=True)
class TickRecord:
    """What one tick saw and did (telemetry builds State messages from it)."""

    t_ns: int
    mode: str
    setpoint_n: float
    tension_n: float
    raw_v: float
    voltage_v: float
    u_ff_v: float = 0.0
    u_fb_v: float = 0.0
    temperature_c: float = 0.0
    faults: tuple[str, ...] = ()
    reading_ok: bool = True


@dataclass
class LoopStats:
    """Counters and a window of tick-start lateness (ns) for jitter percentiles."""

    ticks: int = 0
    missed_deadlines: int = 0
    telemetry_failures: int = 0
    hook_failures: int = 0
    bad_readings: int = 0
    write_failures: int = 0
    open_loop_derated: int = 0  # open-loop ticks cut to the thermal ceiling
    lateness_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    _n: int = 0
    # a set in a host: every tick starts with the host's cycle, so its lateness window is the
    # host's (one record per cycle instead of one per set)
    lateness_of: LoopStats | None = None

    def add_lateness(self, late_ns: int) -> None:
        buf = self.lateness_ns
        buf[self._n % buf.size] = late_ns
        self._n += 1

    def lateness(self) -> np.ndarray:
        if self.lateness_of is not None:
            return self.lateness_of.lateness()
        return self.lateness_ns[: min(self._n, self.lateness_ns.size)]

    def jitter_us(self) -> dict[str, float]:
        """p50/p99/max of tick-start lateness in microseconds over the window."""
        lat = self.lateness()
        if lat.size == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
        q = np.percentile(lat, [50, 99]) / 1e3
        return {
            "p50": float(q[0]),
            "p99": float(q[1]),
            "max": float(lat.max() / 1e3),
            "n": int(lat.size),
        }


class ControlLoop:
    """Owns the DAQ, controller and lifecycle of one set while it runs."""

    def __init__(
        self,
        daq: DaqBackend,
        controller: ControllerLike,
        clock: Clock,
        config: LoopConfig | None = None,
        *,
        lifecycle: Lifecycle | None = None,
        on_event: EventSink | None = None,
        telemetry: Callable[[TickRecord], None] | None = None,
        before_tick: Callable[[int], None] | None = None,
    ) -> None:
        self.config = config or LoopConfig()
        self.config.validate()
        self.daq = daq
        self.controller = controller
        self.clock = clock
        self.lifecycle = lifecycle or Lifecycle()
        self.on_event = on_event
        self.telemetry = telemetry
        self.before_tick = before_tick
        self._prev_tick_ns: int | None = None
        self._last_written_v = 0.0
        self.setpoint_n: float | None = None
        self.open_loop: OpenLoopSource | None = None
        self.stats = LoopStats(lateness_ns=np.zeros(self.config.jitter_window, dtype=np.int64))
        self.last: TickRecord | None = None
        self._reading_faults: tuple[str, ...] = ()
        self._next_ns: int | None = None
        self._mode_of_value: Mode | None = None  # the mode whose .value is _mode_value
        self._mode_value = ""

    # ------------------------------------------------------------------ lifecycle

    @property
    def mode(self) -> Mode:
        return self.lifecycle.mode

    def emit(
        self, kind: str, message: str, level: str = "info", detail: dict | None = None
    ) -> None:
        if self.on_event is None:
            return
        try:
            self.on_event(kind, message, level, detail or {})
        except Exception:  # telemetry never breaks control
            self.stats.telemetry_failures += 1

    def request(self, trigger: str, reason: str = "", failure: Failure | None = None) -> Transition:
        """Lifecycle transition; leaving an energised mode writes 0 V immediately."""
        was_energised = self.lifecycle.energised
        tr = self.lifecycle.request(trigger, self.clock.now_ns(), reason, failure)
        if tr.accepted and was_energised and not self.lifecycle.energised:
            self.daq.safe()
            self.controller.reset()
            self.open_loop = None
        if tr.accepted and tr.to_mode is Mode.ACTIVE and tr.from_mode is not Mode.ACTIVE:
            self.controller.reset()  # bumpless start from a clean integrator
        if tr.changed:
            level = "info"
            if tr.to_mode is Mode.SAFE:
                level = "warning"
            elif tr.to_mode is Mode.FAULT:
                level = "error"
            detail = {"from": tr.from_mode.value, "to": tr.to_mode.value, "trigger": trigger}
            if failure is not None:
                detail.update(code=failure.code, retryable=failure.retryable)
            self.emit(
                "lifecycle",
                f"{tr.from_mode.value} -> {tr.to_mode.value}: {tr.reason}",
                level,
                detail,
            )
        return tr

    def go_safe(self, code: str, message: str, retryable: bool = True) -> Transition:
        """0 V now and leave closed loop (safe, or fault when not retryable)."""
        self.daq.safe()
        return self.request("fault", message, Failure(code, message, retryable))

    # ------------------------------------------------------------------ one tick

    def tick(self) -> TickRecord:
        """One read -> update -> write at the clock's current time."""
        t_ns = self.clock.now_ns()
        if self._prev_tick_ns is not None:
            # the last write was held until now, however late this tick is (thermal estimate)
            self.controller.held_for((t_ns - self._prev_tick_ns) / 1e9, self._last_written_v)
        self._prev_tick_ns = t_ns
        if self.before_tick is not None:
            try:
                self.before_tick(t_ns)
            except Exception as e:
                self.stats.hook_failures += 1
                if self.lifecycle.energised:
                    self.go_safe("agent_internal_error", f"tick hook failed: {e!r}")
        reading = self.daq.read()
        self._watch_reading(reading)
        mode = self.lifecycle.mode
        sp = self.setpoint_n
        out: ControlOutput | None = None
        voltage = 0.0
        if mode is Mode.ACTIVE and reading.ok and sp is not None:
            out = self.controller.update(sp, reading.tension_n, True)
            adapt = getattr(self.controller, "adapt", None)
            if adapt is not None:  # online adaptation: an info event whose detail.code is
                change = adapt.take_change()  # "ff_faded" / "ff_restored", with the figures
                if change is not None:
                    code = change.pop("kind")
                    level = "warning" if code == "ff_faded" else "info"
                    self.emit(
                        "info", f"{code}: {change['message']}", level, dict(change, code=code)
                    )
            bad = [f for f in out.faults if f in self.config.safe_on_faults] if out.faults else ()
            u = out.voltage_v
            if bad or not math.isfinite(u):
                self.go_safe(bad[0] if bad else "nonfinite", f"controller fault {bad or u}")
                voltage = 0.0
            else:
                voltage = u
        elif mode is Mode.IDENTIFYING and reading.ok and self.open_loop is not None:
            u = self.open_loop.voltage_at(t_ns)
            if u is None:
                self.open_loop = None
                self.request("identify_done", "experiment finished")
                voltage = 0.0
            else:
                voltage = min(max(float(u), 0.0), self.config.identify_max_v)
                if not math.isfinite(voltage):
                    voltage = 0.0
                voltage = self._thermal_cap(voltage)
        else:
            # disarmed: the controller still sees the samples (observer, bumpless), output 0 V
            if reading.ok:
                out = self.controller.update(
                    sp if sp is not None else 0.0, reading.tension_n, False
                )
        written = self._write(voltage if self.lifecycle.energised else 0.0)
        self._last_written_v = written
        if self.lifecycle.mode is Mode.IDENTIFYING and self.open_loop is not None:
            self.open_loop.record(t_ns, written, reading)
        faults = tuple(reading.faults)
        if out is not None and out.faults:
            faults = faults + tuple(out.faults) if faults else tuple(out.faults)
        mode = self.lifecycle.mode
        if mode is not self._mode_of_value:  # Enum.value is a slow descriptor: once per change
            self._mode_of_value, self._mode_value = mode, mode.value
        if out is not None:
            u_ff, u_fb, temp_c = out.u_ff_v, out.u_fb_v, out.temperature_c
        else:
            u_ff = u_fb = temp_c = 0.0
        # positional, in TickRecord's field order (a keyword call of 11 costs twice as much)
        rec = TickRecord(
            t_ns,
            self._mode_value,
            sp if sp is not None else 0.0,
            reading.tension_n,
            reading.raw_v,
            written,
            u_ff,
            u_fb,
            temp_c,
            faults,
            reading.ok,
        )
        self.last = rec
        self.stats.ticks += 1
        if self.telemetry is not None:
            try:
                self.telemetry(rec)
            except Exception:  # telemetry never breaks control
                self.stats.telemetry_failures += 1
        return rec

    def _thermal_cap(self, voltage_v: float) -> float:
        """An open-loop voltage under the output stage's ceiling (u_max and the thermal
        observer's derate): the observer guards every output path, not only closed loop."""
        stage = getattr(self.controller, "stage", None)
        ceiling = getattr(stage, "ceiling_v", None)
        if ceiling is None:
            return voltage_v
        try:
            c = float(ceiling())
        except Exception:
            return 0.0
        if not math.isfinite(c):
            return 0.0
        if voltage_v > c:
            self.stats.open_loop_derated += 1
            return max(c, 0.0)
        return voltage_v

    def _write(self, voltage_v: float) -> float:
        try:
            return self.daq.write(voltage_v)
        except Exception as e:
            self.stats.write_failures += 1
            self.daq.safe()
            if self.lifecycle.mode is not Mode.FAULT:
                self.go_safe("daq_write_error", f"DAQ write failed: {e}", retryable=False)
            return 0.0

    def _watch_reading(self, reading: DaqReading) -> None:
        faults = tuple(reading.faults)
        if not reading.ok:
            self.stats.bad_readings += 1
        if faults != self._reading_faults:
            if faults:
                self.emit(
                    "fault",
                    f"DAQ reading: {', '.join(faults)}",
                    "warning",
                    {"faults": list(faults)},
                )
            else:
                self.emit("info", "DAQ reading ok again", "info", {"faults": []})
            self._reading_faults = faults
        fatal = [f for f in faults if f in FATAL_READING_FAULTS] if faults else ()
        if fatal and self.lifecycle.mode is not Mode.FAULT:
            self.go_safe(fatal[0], f"DAQ reports {', '.join(fatal)}", retryable=False)
        elif not reading.ok and self.lifecycle.energised:
            # energised: go_safe writes 0 V now (not energised: this tick writes 0 V anyway)
            self.go_safe(
                faults[0] if faults else "daq_read_error",
                f"bad DAQ reading: {', '.join(faults)}",
            )

    # ------------------------------------------------------------------ running

    def run(
        self,
        stop: threading.Event | Callable[[], bool],
        max_ticks: int | None = None,
    ) -> LoopStats:
        """Tick at the configured rate until ``stop`` (or ``max_ticks``); 0 V on the way out."""
        should_stop = stop.is_set if isinstance(stop, threading.Event) else stop
        period = self.config.period_ns
        nxt = self.clock.now_ns()
        n = 0
        try:
            while not should_stop() and (max_ticks is None or n < max_ticks):
                self.clock.sleep_until_ns(nxt)
                t0 = self.clock.now_ns()
                self.stats.add_lateness(max(0, t0 - nxt))
                self.tick()
                n += 1
                t1 = self.clock.now_ns()
                nxt += period
                if t1 > nxt:
                    skipped = (t1 - nxt) // period + 1
                    self.stats.missed_deadlines += int(skipped)
                    nxt += int(skipped) * period
        finally:
            self.daq.safe()
        return self.stats
