"""Run every benchmark module (``bench/bench_*.py``), print a table, write .bench/results.json.

Each module defines ``run() -> list[bench.common.Result]``. ``python -m bench.run NAME...``
runs only modules whose name contains one of the NAMEs; results merge into the JSON file.
"""

from __future__ import annotations

import importlib
import json
import pkgutil
import sys
import time
import traceback
from pathlib import Path

import bench
from bench.common import Result

OUT = Path(".bench/results.json")


def main(argv: list[str]) -> int:
    names = sorted(
        m.name for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_")
    )
    if argv:
        names = [n for n in names if any(a in n for a in argv)]
    results: list[Result] = []
    failed = []
    for name in names:
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", flush=True)
        try:
            mod = importlib.import_module(f"bench.{name}")
            results.extend(mod.run())
        except Exception:
            traceback.print_exc()
            failed.append(name)
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", flush=True)
    OUT.parent.mkdir(exist_ok=True)
    merged = json.loads(OUT.read_text()) if OUT.exists() else {}
    merged.update({r.name: r.value for r in results})
    OUT.write_text(json.dumps(merged, indent=2, sort_keys=True) + "\n")
    w = max([len(r.name) for r in results] + [10])
    print(f"\n{'benchmark':<{w}}  {'median':>12}  {'unit':<8}  {'target':>10}  {'ratio':>7}  note")
    for r in results:
        tgt = "" if r.target is None else f"{'<=' if r.better == 'lower' else '>='}{r.target:g}"
        ratio = "" if r.ratio is None else f"{r.ratio:.3f}"
        print(f"{r.name:<{w}}  {r.value:>12.4g}  {r.unit:<8}  {tgt:>10}  {ratio:>7}  {r.note}")
    print(f"\nwrote {OUT} ({len(merged)} figures); ratio <= 1 meets the target")
    if failed:
        print(f"FAILED benchmark modules: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
