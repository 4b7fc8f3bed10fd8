"""NI-DAQmx backend: one AO voltage channel to the converter, one AI channel from the gauge.

- AO: ``add_ao_voltage_chan(ao, min_val=0, max_val=u_max_v)`` so the driver itself refuses
  more than the ceiling; AI: ``add_ai_voltage_chan(ai, terminal_config, raw range)``, volts
  converted to newtons with the calibration from the config (``calib_offset_v``,
  ``calib_n_per_v`` are required: there is no plant to ask).
- Software-timed single point by default (the loop's clock paces it); ``hardware_timed``
  configures both tasks for hardware-timed single point at ``rate_hz``.
- A hardware watchdog (``nidaqmx.system.WatchdogTask``) with the AO expiration state 0 V,
  reset on every write, so a hung or killed process leaves the wire unpowered after
  ``watchdog_timeout_s``; devices without watchdog support are reported, not fatal.
- ``nidaqmx`` is imported only here, and only in :meth:`NidaqmxDaq.open`; a missing driver
  (``DaqNotFoundError``) becomes a :class:`DaqError` that says what to install.
"""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

from actuator_agent.clock import Clock
from actuator_agent.daq.base import (
    FAULT_NOT_OPEN,
    FAULT_READ_ERROR,
    DaqBackend,
    DaqConfig,
    DaqError,
    DaqReading,
    SensorCheck,
)
from actuator_agent.daq.multi import device_of


def _load_nidaqmx() -> SimpleNamespace:
    """The pieces of the nidaqmx package this backend uses (tests replace this function)."""
    import nidaqmx
    import nidaqmx.constants as constants
    import nidaqmx.errors as errors
    import nidaqmx.system.watchdog as watchdog

    return SimpleNamespace(
        Task=nidaqmx.Task,
        constants=constants,
        errors=errors,
        WatchdogTask=watchdog.WatchdogTask,
        AOExpirationState=watchdog.AOExpirationState,
    )


def explain_nidaqmx_error(
    nd: Any, e: Exception, what: str, where: str, fallback: str, context: str
) -> DaqError:
    """A fatal DaqError that says what failed and how to go on (shared by the single and the
    multi-channel backend). ``where`` names the channels in the driver-not-found message,
    ``fallback`` the backend to use without the driver, ``context`` is appended to ``what`` in
    the other messages."""
    if nd is not None and isinstance(e, nd.errors.DaqNotFoundError):
        return DaqError(
            f"NI-DAQmx driver not found while {what} for {where}: install NI-DAQmx "
            "(https://www.ni.com/en/support/downloads/drivers/download.ni-daq-mx.html) or "
            f"{fallback}",
            fatal=True,
        )
    if nd is not None and isinstance(e, nd.errors.DaqError):
        code = getattr(e, "error_code", "?")
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return DaqError(f"NI-DAQmx error {code} while {what}{context}: {first}", fatal=True)
    return DaqError(f"{type(e).__name__} while {what}{context}: {e}", fatal=True)


class NidaqmxDaq(DaqBackend):
    """Real hardware through NI-DAQmx (see module doc)."""

    name = "nidaqmx"

    def __init__(self, config: DaqConfig, clock: Clock | None = None) -> None:
        super().__init__(config)
        if config.calib_offset_v is None or config.calib_n_per_v is None:
            raise DaqError(
                f"nidaqmx set {config.set_id}: calib_offset_v and calib_n_per_v must be given "
                "(strain-gauge amplifier calibration, from the fleet file or --config)",
                fatal=True,
            )
        self.clock = clock
        self.check = SensorCheck(config, config.calib_offset_v, config.calib_n_per_v)
        self.nd: SimpleNamespace | None = None
        self.ao_task: Any = None
        self.ai_task: Any = None
        self.watchdog: Any = None
        self.watchdog_note = ""

    def _now_ns(self) -> int:
        return self.clock.now_ns() if self.clock is not None else time.monotonic_ns()

    def _explain(self, e: Exception, what: str) -> DaqError:
        cfg = self.config
        where = f"set {cfg.set_id} (ao {cfg.ao_channel}, ai {cfg.ai_channel})"
        return explain_nidaqmx_error(
            self.nd, e, what, where, "use --daq sim / --daq zenoh-sim", f" for {where}"
        )

    def open(self) -> None:
        cfg = self.config
        try:
            self.nd = _load_nidaqmx()
        except ImportError as e:
            raise DaqError(f"the nidaqmx Python package is not importable: {e}", fatal=True) from e
        nd = self.nd
        c = nd.constants
        try:
            self.ao_task = nd.Task(f"sma-set{cfg.set_id}-ao")
            self.ao_task.ao_channels.add_ao_voltage_chan(
                cfg.ao_channel, min_val=0.0, max_val=float(cfg.u_max_v)
            )
            self.ai_task = nd.Task(f"sma-set{cfg.set_id}-ai")
            self.ai_task.ai_channels.add_ai_voltage_chan(
                cfg.ai_channel,
                terminal_config=getattr(c.TerminalConfiguration, cfg.ai_terminal),
                min_val=float(cfg.raw_min_v),
                max_val=float(cfg.raw_max_v),
            )
            if cfg.hardware_timed:
                for task in (self.ai_task, self.ao_task):
                    task.timing.cfg_samp_clk_timing(
                        float(cfg.rate_hz), sample_mode=c.AcquisitionType.HW_TIMED_SINGLE_POINT
                    )
            self.ao_task.start()
            self.ai_task.start()
            self.ao_task.write(0.0)
        except Exception as e:
            err = self._explain(e, "opening the channels")
            self._release()
            raise err from e
        self.is_open = True
        if cfg.watchdog_timeout_s > 0:
            self._start_watchdog()

    def _start_watchdog(self) -> None:
        nd = self.nd
        cfg = self.config
        try:
            wd = nd.WatchdogTask(
                device_of(cfg.ao_channel),
                task_name=f"sma-set{cfg.set_id}-wdt",
                timeout=float(cfg.watchdog_timeout_s),
            )
            wd.cfg_watchdog_ao_expir_states(
                [
                    nd.AOExpirationState(
                        physical_channel=cfg.ao_channel,
                        expiration_state=0.0,
                        output_type=nd.constants.WatchdogAOExpirState.VOLTAGE,
                    )
                ]
            )
            wd.start()
            self.watchdog = wd
            self.watchdog_note = f"hardware watchdog armed: 0 V after {cfg.watchdog_timeout_s} s"
        except Exception as e:
            # not every device has a watchdog timer: run without it, but say so
            self.watchdog = None
            self.watchdog_note = f"no hardware watchdog on {cfg.ao_channel}: {e}".splitlines()[0]

    def read(self) -> DaqReading:
        t = self._now_ns()
        if not self.is_open or self.ai_task is None:
            return DaqReading(t, float("nan"), float("nan"), False, (FAULT_NOT_OPEN,))
        try:
            raw = self.ai_task.read()
        except Exception:
            return DaqReading(t, float("nan"), float("nan"), False, (FAULT_READ_ERROR,))
        if isinstance(raw, list):
            raw = raw[0] if raw else float("nan")
        return self.check.reading(t, raw)

    def _write_raw(self, voltage_v: float) -> None:
        if self.ao_task is None:
            return
        try:
            self.ao_task.write(float(voltage_v))
        except Exception as e:
            raise self._explain(e, f"writing {voltage_v:.3f} V") from e
        if self.watchdog is not None:
            try:
                self.watchdog.reset_timer()
            except Exception:
                pass

    def _close_raw(self) -> None:
        self._release()

    def _release(self) -> None:
        for name in ("watchdog", "ai_task", "ao_task"):
            task = getattr(self, name)
            if task is None:
                continue
            try:
                if name == "watchdog":
                    task.stop()
                task.close()
            except Exception:
                pass
            setattr(self, name, None)
