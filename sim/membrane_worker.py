"""The membrane worker of ``sma-sim fleet``: a lean process that only solves the film.

``sma-sim fleet`` starts it as ``python -m sim.membrane_worker FD`` (:class:`sim.fleet_server.
MembraneWorker`) with one end of a socket pair as FD, and talks to it with
:class:`multiprocessing.connection.Connection` messages (pickled dicts) on that socket. Not a
``multiprocessing`` spawn: a spawned child re-imports its parent's modules (zenoh, the wire
contract, the plant process's entry point) and the spawn start method runs multiprocessing's
resource tracker as one more process; this one imports only the film solver (numpy,
scipy.sparse, scikit-fem) and, with a sensor, the wire codec for its frames. The first
message is the worker's arguments (:func:`serve`'s keywords); then the protocol of
:func:`serve`. When the plant process goes away the socket reads EOF and the worker exits.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any


def _send(conn: Any, msg: dict) -> bool:
    """Send ``msg``; False when the plant process is gone (the worker then exits)."""
    try:
        conn.send(msg)
    except (OSError, ValueError):
        return False
    return True


def serve(
    conn: Any,
    n_sets: int,
    mesh_div: int | None,
    nice: int = 0,
    disturbance: str | None = None,
    schedule: str | None = None,
    sensor: dict | None = None,
) -> None:
    """Solve the membrane for each tensions vector received on ``conn`` (niced, and without
    numpy's huge pages, which stalled the agents' real-time loops: sim.background).

    With a disturbance ``schedule`` (:func:`sim.disturbance.parse_schedule_spec`) the field
    and the sets' authority follow the message's simulated time, and the reply carries the
    clamps' thermal displacement (``_u_th``) for the plant coupling; with ``sensor``
    (:class:`sim.membrane_sensor.SensorConfig` fields) it carries a sensor frame (``_sense``,
    or none when the sensor drops it).
    """
    from sim.background import background_numerics

    background_numerics(nice)
    import numpy as np

    from sim.membrane import Membrane, MembraneConfig

    kw = {"sets_per_edge": n_sets // 4}
    if mesh_div is not None:
        kw["mesh_div"] = mesh_div
    mem = Membrane(MembraneConfig(**kw))
    sched = sens = None
    sched_mtime = None
    if schedule is not None:
        from sim.disturbance import parse_schedule_spec

        sched = parse_schedule_spec(schedule, n_sets)
        sched_mtime = _mtime(schedule)
    if sensor is not None:
        from sim.membrane_sensor import MembraneSensor, SensorConfig

        kw = {k: v for k, v in sensor.items() if k != "fleet"}
        sens = MembraneSensor(mem, SensorConfig(**kw), fleet=str(sensor.get("fleet", "")))
    # the film's coupling for the plant process, which then never builds the film itself
    u_th = None
    if disturbance is not None:
        from sim.membrane import parse_disturbance

        u_th = mem.thermal_clamp_displacement(parse_disturbance(disturbance, n_sets)).tolist()
    if not _send(
        conn,
        {"ready": True, "boundary_stiffness": mem.boundary_stiffness().tolist(), "u_th": u_th},
    ):
        return
    last_field = None
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        try:
            if isinstance(msg, dict):
                tens, t_s, t_ns = msg["tensions"], float(msg["t_s"]), int(msg["t_ns"])
            else:
                tens, t_s, t_ns = msg, 0.0, time.time_ns()
            t = np.asarray(tens, dtype=np.float64)[:n_sets]
            out: dict = {}
            dist: Any = disturbance
            if sched is not None:
                m = _mtime(schedule)
                if m != sched_mtime:  # a scenario script rewrote the file: reload it
                    sched_mtime = m
                    try:
                        sched = parse_schedule_spec(schedule, n_sets)
                    except ValueError as e:
                        if not _send(conn, {"error": f"schedule reload: {e}"[:500]}):
                            return
                        continue
                dist, auth = sched.at(sched.time_of(t_ns, t_s))
                t = np.maximum(auth * t, 0.0)
                if dist != last_field:
                    out["_u_th"] = [float(x) for x in mem.thermal_clamp_displacement(dist)]
                    last_field = dist
            res = mem.solve(t, dist)
            out.update(res.wire_fields())
            if sens is not None:
                fr = _sense_frame(sens, res, t_ns)
                if fr is not None:
                    out["_sense"] = fr
            reply = out
        except Exception as e:
            reply = {"error": repr(e)[:500]}
        if not _send(conn, reply):
            return


def _mtime(spec: str) -> float | None:
    """Modification time of a schedule file (None for a CLI spec or a missing file)."""
    if not spec.endswith(".toml"):
        return None
    try:
        return os.stat(spec).st_mtime_ns
    except OSError:
        return None


def _sense_frame(sens: Any, res: Any, t_ns: int) -> bytes | None:
    """A sensor frame (encoded MembraneSense) from a full membrane solution, or None when dropped. The Voigt
    stress is rebuilt from the principal stresses and direction."""
    import numpy as np

    m = 0.5 * (res.sigma1_pa + res.sigma2_pa)
    r = 0.5 * (res.sigma1_pa - res.sigma2_pa)
    c2, s2 = np.cos(2 * res.angle_rad), np.sin(2 * res.angle_rad)
    stress = np.column_stack([m + r * c2, m - r * c2, r * s2])
    fr = sens.frame(0.0, stress, res.tensions_n, t0_ns=t_ns, wrinkled=res.wrinkled)
    if sens.drop():
        return None
    from contract import wire

    return wire.encode(fr)


def main(argv: list[str] | None = None) -> int:
    """``python -m sim.membrane_worker FD``: serve the plant process on socket FD."""
    from multiprocessing.connection import Connection

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not args[0].isdigit():
        print("usage: python -m sim.membrane_worker FD (started by sma-sim fleet)", file=sys.stderr)
        return 2
    conn = Connection(int(args[0]))
    try:
        kwargs = conn.recv()
    except (EOFError, OSError):
        return 0
    serve(conn, **kwargs)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
