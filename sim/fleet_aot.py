"""``fleet_run`` compiled ahead of time: the fleet's plants without numba or LLVM at run time.

``sma-sim fleet``'s plant process steps 20 coupled plants at 1 kHz. Compiled just in time,
numba and LLVM are most of that process's memory (bench/NOTES.md), although they only load
the same machine code from numba's cache. Interpreted, the plants do not fit the CPU (the
same notes). So :func:`build` compiles :func:`sim.fleet_kernel.fleet_run` with numba's
ahead-of-time compiler (``numba.pycc``, the same flags and the host CPU as the JIT: the
results are bit-identical, tests/test_fleet_aot.py) into a small extension module that
imports nothing but numpy's array ABI, and :func:`load` imports it without numba.

The module lives in a cache directory (``$SMA_AOT_DIR``, default ``~/.cache/sma/aot``) under
a key of everything its machine code depends on: the kernel sources and this build
(``plant_kernel.py``, ``fleet_kernel.py``, ``_jit.py``, this file), the numba, llvmlite and Python versions, the
machine and the CPU's feature flags. A changed kernel has a new key, so a stale build is
never loaded. ``sma-sim build-kernels`` builds it (the Makefile's bench and demo targets do
so first); without a build ``sma-sim fleet`` falls back to the JIT and says so.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.metadata
import importlib.util
import os
import platform
import shutil
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

ENV_DIR = "SMA_AOT_DIR"
MODULE = "sma_fleet_aot"
_SOURCES = ("plant_kernel.py", "fleet_kernel.py", "_jit.py", "fleet_aot.py")


def cache_root() -> Path:
    """Where builds are kept: ``$SMA_AOT_DIR`` or ``~/.cache/sma/aot``."""
    env = os.environ.get(ENV_DIR)
    return Path(env) if env else Path.home() / ".cache" / "sma" / "aot"


def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "none"


def build_key() -> str:
    """Hash of the kernel sources, the compiler and Python versions and the CPU."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in _SOURCES:
        h.update(name.encode() + b"\0" + (here / name).read_bytes() + b"\0")
    for part in (
        _version("numba"),
        _version("llvmlite"),
        _version("numpy"),
        sys.version,
        platform.machine(),
        _cpu_flags(),
    ):
        h.update(part.encode() + b"\0")
    return h.hexdigest()[:24]


def module_path(root: Path | None = None) -> Path:
    """The extension module this source and machine would use (built or not)."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return (root or cache_root()) / build_key() / f"{MODULE}{suffix}"


def load(root: Path | None = None) -> Callable[..., None] | None:
    """The ahead-of-time ``fleet_run``, or None when it is not built for this source and
    machine. Does not import numba."""
    path = module_path(root)
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location(MODULE, path)
    if spec is None or spec.loader is None:
        return None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.fleet_run


@contextlib.contextmanager
def _pycc_flags(flags: dict) -> Iterator[None]:
    """numba.pycc compiles exports with default flags; give them ``flags`` (fleet_run's)."""
    import numba.pycc.compiler as pcc
    from numba.core.compiler import Flags
    from numba.core.cpu import FastMathOptions

    class KernelFlags(Flags):
        def __init__(self, *a, **kw) -> None:
            super().__init__(*a, **kw)
            self.error_model = flags.get("error_model", "python")
            if "fastmath" in flags:
                self.fastmath = FastMathOptions(flags["fastmath"])

    saved = pcc.Flags
    pcc.Flags = KernelFlags
    try:
        yield
    finally:
        pcc.Flags = saved


def build(root: Path | None = None, force: bool = False) -> Path:
    """Compile ``fleet_run`` ahead of time into the cache (imports numba; slow, run once).
    Returns the module's path; a build already there is kept unless ``force``."""
    path = module_path(root)
    if path.is_file() and not force:
        return path
    from sim import _jit

    _jit.use_engine("numba")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc's deprecation notice
        from numba.pycc import CC

        from sim.fleet_kernel import FLAGS, SIGNATURE, fleet_run

        path.parent.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=path.parent.parent))
        try:
            cc = CC(MODULE)
            cc.output_dir = str(tmp)
            cc.target_cpu = "host"  # as the JIT: the same machine code, bit-identical results
            cc.export("fleet_run", SIGNATURE)(fleet_run.py_func)
            with _pycc_flags(FLAGS):
                cc.compile()
            built = tmp / path.name
            if not built.is_file():
                raise RuntimeError(f"numba.pycc wrote no {path.name} in {tmp}")
            path.parent.mkdir(exist_ok=True)
            os.replace(built, path)  # atomic: a concurrent loader sees all of it or nothing
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return path
