"""Warm every numba kernel into the on-disk cache before any control loop runs.

Each package module that owns kernels exposes ``warmup()`` (or warms at import, like
``sim.plant``); this calls them in a fixed order. A file lock serialises warm-ups across
processes, so when 20 agents start at once with a cold cache one compiles and the others
wait, then load from the cache, instead of 20 compiling on 2 cores. Idempotent: with a warm
cache it only loads.
"""

from __future__ import annotations

import fcntl
import importlib
import os
import tempfile
import time
from pathlib import Path

# (module, function or None when importing is the warm-up)
WARMUP_MODULES: tuple[tuple[str, str | None], ...] = (
    ("actuator_agent.set_model", "warmup"),
    ("actuator_agent.hysteresis.maxwell_kernels", "warmup"),
    ("actuator_agent.hysteresis.maxwell_inverse", "warmup"),
    ("actuator_agent.hysteresis.preisach_kernels", "warmup"),
    ("actuator_agent.hysteresis.prandtl_ishlinskii", "warmup"),
    ("actuator_agent.hysteresis.lag", "warmup"),
    ("actuator_agent.hysteresis.thermal", "warmup"),
    ("actuator_agent.feedforward", "warmup"),
    ("actuator_agent.controller", "warmup"),
    ("actuator_agent.identify", "warmup"),
    ("sim.plant", None),
    ("sim.plant_kernel", "warmup"),
    ("sim.fleet", "warmup"),
)


def lock_path() -> Path:
    return Path(tempfile.gettempdir()) / f"sma-numba-warmup-{os.getuid()}.lock"


def warmup(modules: tuple[tuple[str, str | None], ...] = WARMUP_MODULES) -> list[dict]:
    """Run every available warm-up under the cross-process lock; returns per-module rows
    ``{"module", "status" ("ok"|"absent"|"no warmup"|"error: ..."), "seconds"}``."""
    rows = []
    with open(lock_path(), "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            for mod_name, fn_name in modules:
                t0 = time.perf_counter()
                try:
                    mod = importlib.import_module(mod_name)
                except ModuleNotFoundError as e:
                    if e.name and mod_name.startswith(e.name):
                        rows.append({"module": mod_name, "status": "absent", "seconds": 0.0})
                        continue
                    rows.append({"module": mod_name, "status": f"error: {e}", "seconds": 0.0})
                    continue
                except Exception as e:
                    rows.append({"module": mod_name, "status": f"error: {e!r}", "seconds": 0.0})
                    continue
                status = "ok"
                if fn_name is not None:
                    fn = getattr(mod, fn_name, None)
                    if fn is None:
                        status = "no warmup"
                    else:
                        try:
                            fn()
                        except Exception as e:
                            status = f"error: {e!r}"
                rows.append(
                    {
                        "module": mod_name,
                        "status": status,
                        "seconds": round(time.perf_counter() - t0, 4),
                    }
                )
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
    return rows
