"""Warm every numba kernel into the on-disk cache before any control loop runs.

Each package module that owns kernels exposes ``warmup()`` (or warms at import, like
``sim.plant``); this calls them in a fixed order. Idempotent: with a warm cache it only
loads.

Many processes at once (20 agents starting together): a stamp file records that a warm-up
completed for the current sources (a hash of the package files' sizes and mtimes, the
Python and numba versions: what numba's own cache is keyed on). With a valid stamp every
process loads from the cache in parallel, without any lock. Without one, the first process
takes an exclusive file lock and compiles; the others wait on the lock, find the stamp
written, and then load in parallel instead of 20 compiling on 2 cores.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib
import os
import sys
import tempfile
import time
from pathlib import Path

# (module, function or None when importing is the warm-up)
WARMUP_MODULES: tuple[tuple[str, str | None], ...] = (
    ("actuator_agent.model.set_model", "warmup"),
    ("actuator_agent.hysteresis.maxwell_kernels", "warmup"),
    ("actuator_agent.hysteresis.maxwell_inverse", "warmup"),
    ("actuator_agent.hysteresis.preisach_kernels", "warmup"),
    ("actuator_agent.hysteresis.prandtl_ishlinskii", "warmup"),
    ("actuator_agent.hysteresis.lag", "warmup"),
    ("actuator_agent.hysteresis.thermal", "warmup"),
    ("actuator_agent.control.feedforward", "warmup"),
    ("actuator_agent.control.controller", "warmup"),
    ("actuator_agent.model.identify", "warmup"),
    ("sim.plant", None),
    ("sim.plant_kernel", "warmup"),
    ("sim.fleet", "warmup"),
)


def lock_path() -> Path:
    return Path(tempfile.gettempdir()) / f"sma-numba-warmup-{os.getuid()}.lock"


def stamp_path() -> Path:
    return Path(tempfile.gettempdir()) / f"sma-numba-warmup-{os.getuid()}.stamp"


def source_key() -> str:
    """Hash of what the numba cache depends on: sources (size, mtime), Python, numba."""
    import numba

    import actuator_agent
    import sim

    h = hashlib.sha256(f"{sys.version}|{numba.__version__}".encode())
    for pkg in (actuator_agent, sim):
        root = Path(pkg.__file__).parent
        for f in sorted(root.rglob("*.py")):
            st = f.stat()
            h.update(f"{f}|{st.st_size}|{st.st_mtime_ns}".encode())
    return h.hexdigest()


def _stamp_ok(key: str, modules: tuple) -> bool:
    try:
        lines = stamp_path().read_text().splitlines()
    except OSError:
        return False
    return bool(lines) and lines[0] == key and set(_names(modules)) <= set(lines[1:])


def _names(modules: tuple) -> list[str]:
    return [m for m, _ in modules]


def warmup(modules: tuple[tuple[str, str | None], ...] = WARMUP_MODULES) -> list[dict]:
    """Run every available warm-up; returns per-module rows ``{"module", "status" ("ok" |
    "absent" | "no warmup" | "error: ..."), "seconds"}`` (see the module doc on locking)."""
    key = source_key()
    if _stamp_ok(key, modules):
        return _run(modules)
    with open(lock_path(), "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            rows = _run(modules)
            if not any(r["status"].startswith("error") for r in rows):
                done = set(_names(modules))
                if _stamp_ok(key, ()):
                    done |= set(stamp_path().read_text().splitlines()[1:])
                tmp = stamp_path().with_suffix(f".{os.getpid()}.tmp")
                tmp.write_text("\n".join([key, *sorted(done)]) + "\n")
                tmp.replace(stamp_path())
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
    return rows


def _run(modules: tuple[tuple[str, str | None], ...]) -> list[dict]:
    rows = []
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
            {"module": mod_name, "status": status, "seconds": round(time.perf_counter() - t0, 4)}
        )
    return rows
