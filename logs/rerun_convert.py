"""Turn recorded (or live) fleet columns into a rerun recording with an engineer's blueprint.

Everything is sent with ``rr.send_columns`` (one call per series), because per-sample
``rr.log`` manages about 20k samples/s. Entity layout (timeline ``time`` = the sender's t_ns;
``log_time`` is rerun's own and must not be used):

- ``sets/set_NN/{setpoint,tension,error,voltage,u_ff,u_fb,temperature,mode}`` scalars
- ``sets/set_NN/hysteresis`` 2D points (voltage, -tension), one batch per second of data
- ``membrane/{stress,wrinkles}`` images, ``membrane/wrinkled_fraction`` scalars
- ``events/set_NN`` and ``events/supervisor`` text logs

The blueprint has a fleet tab (all tensions and errors, the membrane maps, the event log) and a
tab per set (setpoint vs tension, voltage with its FF and FB parts, the hysteresis loop).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from contract import wire
from logs.columns import Loaded, Table

TIMELINE = "time"
STATE_SERIES = {  # entity leaf -> (column, colour)
    "setpoint": ("setpoint_n", (150, 150, 150)),
    "tension": ("tension_n", (31, 119, 180)),
    "error": ("error_n", (214, 39, 40)),
    "voltage": ("voltage_v", (44, 160, 44)),
    "u_ff": ("u_ff_v", (255, 127, 14)),
    "u_fb": ("u_fb_v", (148, 103, 189)),
    "temperature": ("temperature_c", (140, 86, 75)),
    "mode": ("mode", (127, 127, 127)),
}
# the State fields a view loads: t_ns and every plotted column that is a wire.State field
# (error_n is derived); the names come from the Struct, so a renamed field fails here
STATE_FIELDS = ("t_ns", *(c for c, _ in STATE_SERIES.values() if c in wire.State.__struct_fields__))
assert set(STATE_FIELDS) | {"error_n"} >= {c for c, _ in STATE_SERIES.values()}
HYST_WINDOW_S = 1.0
LEVELS = {"debug": "DEBUG", "info": "INFO", "warning": "WARN", "error": "ERROR"}


def set_path(set_id: int) -> str:
    return f"sets/set_{set_id:02d}"


def _time(t_ns: np.ndarray) -> rr.TimeColumn:
    return rr.TimeColumn(TIMELINE, timestamp=np.asarray(t_ns, np.int64).view("datetime64[ns]"))


def send_series_styles(rec: rr.RecordingStream, set_ids: Iterable[int]) -> None:
    """Static names and colours of every per-set series."""
    for sid in set_ids:
        base = set_path(sid)
        for leaf, (_col, color) in STATE_SERIES.items():
            rr.log(
                f"{base}/{leaf}",
                rr.SeriesLines(names=f"{leaf} {sid}", colors=[color]),
                static=True,
                recording=rec,
            )
        rr.log(
            f"{base}/hysteresis", rr.Points2D.from_fields(radii=0.02), static=True, recording=rec
        )


PIECE_ROWS = 32_768  # rows per send_columns call (see send_state)


def _pieces(ends: np.ndarray, piece_rows: int) -> list[tuple[int, int, int, int]]:
    """Cut windows (inclusive end rows ``ends``) into pieces of about ``piece_rows`` rows.

    Returns (row_start, row_end, window_start, window_end); cuts fall on window ends only, so
    every hysteresis batch stays whole.
    """
    out = []
    r0, w0 = 0, 0
    nw = ends.shape[0]
    while w0 < nw:
        w1 = int(np.searchsorted(ends, r0 + piece_rows - 1, side="right"))
        w1 = min(max(w1, w0 + 1), nw)
        r1 = int(ends[w1 - 1]) + 1
        out.append((r0, r1, w0, w1))
        r0, w0 = r1, w1
    return out


def send_state(
    rec: rr.RecordingStream,
    set_id: int,
    cols: dict[str, np.ndarray],
    piece_rows: int = PIECE_ROWS,
    t0_ns: int | None = None,
) -> int:
    """Send one set's State columns (t_ns, setpoint_n, tension_n, ...); returns samples sent.

    Sent in pieces of about ``piece_rows`` rows cut at hysteresis window ends: rerun 0.41
    encodes many 32k-row chunks ~4x faster than one chunk per series of an hour (measured:
    20 sets x 360k rows, 17.5 s as 1 chunk per series, 3.9-4.8 s in 10k-90k-row pieces).
    Hysteresis windows count from ``t0_ns`` (default: the first sample).
    """
    t = cols["t_ns"]
    if t.shape[0] == 0:
        return 0
    if np.any(t[1:] < t[:-1]):
        order = np.argsort(t, kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        t = cols["t_ns"]
    base = set_path(set_id)
    series = {
        leaf: np.asarray(
            cols["setpoint_n"] - cols["tension_n"] if col == "error_n" else cols[col], np.float64
        )
        for leaf, (col, _) in STATE_SERIES.items()
    }
    # hysteresis: (voltage, -tension) points, one batch per window ending at its last sample
    win = (t - (t[0] if t0_ns is None else t0_ns)) // int(HYST_WINDOW_S * 1e9)
    cuts = np.flatnonzero(np.diff(win)) + 1
    lengths = np.diff(np.concatenate([[0], cuts, [t.shape[0]]]))
    ends = np.concatenate([cuts, [t.shape[0]]]) - 1
    pos = np.column_stack([cols["voltage_v"], -cols["tension_n"]]).astype(np.float32)
    n = 0
    for r0, r1, w0, w1 in _pieces(ends, piece_rows):
        idx = [_time(t[r0:r1])]
        for leaf, v in series.items():
            rr.send_columns(
                f"{base}/{leaf}",
                indexes=idx,
                columns=rr.Scalars.columns(scalars=v[r0:r1]),
                recording=rec,
            )
            n += r1 - r0
        rr.send_columns(
            f"{base}/hysteresis",
            indexes=[_time(t[ends[w0:w1]])],
            columns=rr.Points2D.columns(positions=pos[r0:r1]).partition(lengths[w0:w1]),
            recording=rec,
        )
    return n


class StateStream:
    """Sends sets' State columns that arrive in pieces (columns.load's ``on_rows``).

    Each set's hysteresis windows count from its first sample, and the rows of a set's last,
    possibly unfinished window wait for the next piece, so the batches sent equal those of one
    :func:`send_state` call over the whole set (for time-ordered pieces; a late sample of a
    window already sent goes out in a second batch at the same time: still sent exactly once).
    """

    def __init__(self, rec: rr.RecordingStream) -> None:
        self.rec = rec
        self.t0_ns: dict[int, int] = {}
        self.held: dict[int, dict[str, np.ndarray]] = {}
        self.samples = 0

    def add(self, set_id: int, cols: dict[str, np.ndarray]) -> None:
        held = self.held.pop(set_id, None)
        if held is not None:
            cols = {k: np.concatenate([held[k], cols[k]]) for k in held}
        t = cols["t_ns"]
        if t.shape[0] == 0:
            return
        if np.any(t[1:] < t[:-1]):
            order = np.argsort(t, kind="stable")
            cols = {k: v[order] for k, v in cols.items()}
            t = cols["t_ns"]
        t0 = self.t0_ns.setdefault(set_id, int(t[0]))
        w = int(HYST_WINDOW_S * 1e9)
        last_start = t0 + ((int(t[-1]) - t0) // w) * w
        cut = int(np.searchsorted(t, last_start, side="left"))
        self.held[set_id] = {k: v[cut:] for k, v in cols.items()}
        if cut:
            self.samples += send_state(
                self.rec, set_id, {k: v[:cut] for k, v in cols.items()}, t0_ns=t0
            )

    def finish(self) -> int:
        """Send what is held; returns the samples sent in total."""
        for sid, cols in sorted(self.held.items()):
            self.samples += send_state(self.rec, sid, cols, t0_ns=self.t0_ns[sid])
        self.held.clear()
        return self.samples


_LUTS: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def _lut(cmap: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) uint8 table of a matplotlib colormap and its 'bad' (NaN) colour, built once."""
    lut = _LUTS.get(cmap)
    if lut is None:
        import matplotlib

        cm = matplotlib.colormaps[cmap]
        table = (cm(np.arange(cm.N))[:, :3] * 255).astype(np.uint8)
        bad = (np.asarray(cm.get_bad())[:3] * 255).astype(np.uint8)
        lut = _LUTS[cmap] = (table, bad)
    return lut


def _rgb(values: np.ndarray, n: int, cmap: str) -> np.ndarray:
    """Values normalised to [0, 1] then coloured; same bins as ``colormap(x)`` (x * N, floor,
    1.0 into the last bin) via a cached table, since calling matplotlib per image dominated.
    One image of :func:`_rgb_many`."""
    return _rgb_many([np.asarray(values, float).reshape(-1)], n, cmap)[0]


def _rgb_many(grids: Sequence[Sequence[float]], n: int, cmap: str) -> np.ndarray:
    """:func:`_rgb` of many n x n grids at once, (k, n, n, 3): the same arithmetic per image
    with the per-image minimum and maximum broadcast (one numpy pass instead of k; the
    per-image calls cost ~1 s an hour)."""
    a = np.asarray(grids, float).reshape(-1, n, n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN grids: NaN bounds, as in _rgb
        lo = np.nanmin(a, axis=(1, 2), keepdims=True)
        hi = np.nanmax(a, axis=(1, 2), keepdims=True)
    span = hi > lo
    x = np.zeros_like(a)
    np.divide(a - lo, hi - lo, out=x, where=np.broadcast_to(span, a.shape))
    table, bad = _lut(cmap)
    nan = np.isnan(x)
    idx = np.clip(np.where(nan, 0.0, x) * table.shape[0], 0, table.shape[0] - 1).astype(np.intp)
    out = table[idx]
    if nan.any():
        out[nan] = bad
    return out


def _rgb_ref(values: np.ndarray, n: int, cmap: str) -> np.ndarray:
    """Reference of :func:`_rgb`: matplotlib's colormap call."""
    import matplotlib

    a = np.asarray(values, float).reshape(n, n)
    lo, hi = float(np.nanmin(a)), float(np.nanmax(a))
    x = (a - lo) / (hi - lo) if hi > lo else np.zeros_like(a)
    return (matplotlib.colormaps[cmap](x)[..., :3] * 255).astype(np.uint8)


def send_membrane(rec: rr.RecordingStream, msgs: Sequence[wire.MembraneState]) -> int:
    """Wrinkled fraction as scalars (batched) and the stress / wrinkle maps as images."""
    if not msgs:
        return 0
    t = np.array([m.t_ns for m in msgs], np.int64)
    for name in ("wrinkled_fraction", "interior_wrinkled_fraction", "edge_wrinkled_fraction"):
        rr.send_columns(
            f"membrane/{name}",
            indexes=[_time(t)],
            columns=rr.Scalars.columns(scalars=[getattr(m, name) for m in msgs]),
            recording=rec,
        )
    # the maps as one column per entity (an rr.log per image cost ~0.5 ms: 3.6 s an hour)
    maps = [m for m in msgs if m.grid_n > 0 and len(m.stress_grid_pa) == m.grid_n**2]
    for entity, attr, cmap in (
        ("membrane/stress", "stress_grid_pa", "viridis"),
        ("membrane/wrinkles", "wrinkle_grid", "magma"),
    ):
        sel = [m for m in maps if len(getattr(m, attr)) == m.grid_n**2]
        if not sel:
            continue
        sizes = {m.grid_n for m in sel}
        if len(sizes) == 1:
            imgs = list(_rgb_many([getattr(m, attr) for m in sel], sizes.pop(), cmap))
        else:
            imgs = [_rgb(getattr(m, attr), m.grid_n, cmap) for m in sel]
        rr.send_columns(
            entity,
            indexes=[_time(np.array([m.t_ns for m in sel], np.int64))],
            columns=rr.Image.columns(
                buffer=[img.tobytes() for img in imgs],
                format=[
                    rr.components.ImageFormat(
                        width=m.grid_n, height=m.grid_n, color_model="RGB", channel_datatype="U8"
                    )
                    for m in sel
                ],
            ),
            recording=rec,
        )
    return len(msgs)


def send_events(rec: rr.RecordingStream, entity: str, msgs: Sequence[wire.Message]) -> int:
    """Agent or supervisor events as one batched text log."""
    if not msgs:
        return 0
    t = np.array([m.t_ns for m in msgs], np.int64)
    order = np.argsort(t, kind="stable")
    text = [f"[{msgs[i].kind}] {msgs[i].message}" for i in order]  # type: ignore[attr-defined]
    level = [LEVELS.get(msgs[i].level, "INFO") for i in order]  # type: ignore[attr-defined]
    rr.send_columns(
        entity,
        indexes=[_time(t[order])],
        columns=rr.TextLog.columns(text=text, level=level),
        recording=rec,
    )
    return len(msgs)


def state_columns(tab: Table) -> dict[str, np.ndarray]:
    c = dict(tab.cols)
    c["mode"] = c["mode"].astype(np.float64)
    return c


def convert(loaded: Loaded, rec: rr.RecordingStream) -> dict[str, int]:
    """Send a whole loaded recording; returns counts per kind."""
    states = loaded.set_tables("state")
    send_series_styles(rec, states)
    counts = {"state_samples": 0}
    for sid, tab in states.items():
        counts["state_samples"] += send_state(rec, sid, state_columns(tab))
    counts.update(convert_low_rate(loaded, rec))
    return counts


def convert_low_rate(loaded: Loaded, rec: rr.RecordingStream) -> dict[str, int]:
    """Send the membrane states and the event logs; returns their counts."""
    counts = {"membrane": 0, "events": 0}
    for tab in loaded.by_type("membrane_state"):
        counts["membrane"] += send_membrane(rec, tab.messages)
    for tab in loaded.by_type("event"):
        sid = tab.set_id
        counts["events"] += send_events(rec, f"events/set_{sid:02d}", tab.messages)
    for tab in loaded.by_type("supervisor_event"):
        counts["events"] += send_events(rec, "events/supervisor", tab.messages)
    counts["flatness"] = send_flatness_feedback(
        rec,
        [m for tab in loaded.by_type("supervisor_event") for m in tab.messages],
        [m for tab in loaded.by_type("membrane_state") for m in tab.messages],
    )
    return counts


def send_flatness_feedback(
    rec: rr.RecordingStream,
    sup_events: Sequence[wire.SupervisorEvent],
    membrane: Sequence[wire.MembraneState],
) -> int:
    """The flatness loop next to the truth: ``flatness/truth_cv`` (the simulator's interior CV),
    ``flatness/predicted_cv`` (the loop's estimate, per sensor frame), ``flatness/oracle_cv``
    (the planner told the true disturbance, from ``flatness_oracle`` events) and the estimated
    authority of every set (``flatness/authority/set_NN``). Only when the loop ran."""
    est = [e for e in sup_events if e.kind == "flatness_estimate" and "predicted_cv" in e.detail]
    orc = [e for e in sup_events if e.kind == "flatness_oracle"]
    if not est and not orc:
        return 0
    n = 0
    if membrane:
        t = np.array([m.t_ns for m in membrane], np.int64)
        cv = [m.interior_tension_cv for m in membrane]
        rr.send_columns("flatness/truth_cv", indexes=[_time(t)],
                        columns=rr.Scalars.columns(scalars=cv), recording=rec)  # fmt: skip
        n += len(t)
    if est:
        t = np.array([e.detail.get("sample_t_ns", e.t_ns) for e in est], np.int64)
        rr.send_columns("flatness/predicted_cv", indexes=[_time(t)],
                        columns=rr.Scalars.columns(scalars=[float(e.detail["predicted_cv"])
                                                            for e in est]),
                        recording=rec)  # fmt: skip
        auth = [e.detail.get("authority") for e in est]
        if all(isinstance(a, list) and len(a) == len(auth[0]) for a in auth):
            arr = np.array(auth, dtype=float)
            for i in range(arr.shape[1]):
                rr.send_columns(f"flatness/authority/set_{i:02d}", indexes=[_time(t)],
                                columns=rr.Scalars.columns(scalars=arr[:, i]),
                                recording=rec)  # fmt: skip
        n += len(t)
    for e in orc:
        t_ns, ocv = e.detail.get("t_ns"), e.detail.get("oracle_cv")
        if isinstance(t_ns, list) and isinstance(ocv, list) and len(t_ns) == len(ocv) > 0:
            rr.send_columns("flatness/oracle_cv", indexes=[_time(np.array(t_ns, np.int64))],
                            columns=rr.Scalars.columns(scalars=[float(x) for x in ocv]),
                            recording=rec)  # fmt: skip
            n += len(t_ns)
    return n


def blueprint(set_ids: Sequence[int], membrane: bool = True) -> rrb.Blueprint:
    """Fleet overview tab + one tab per set."""
    sids = list(set_ids)
    fleet_views: list = [
        rrb.Horizontal(
            rrb.TimeSeriesView(
                name="Fleet tensions (N)",
                origin="/sets",
                contents=[f"/{set_path(s)}/tension" for s in sids],
            ),
            rrb.TimeSeriesView(
                name="Fleet errors: setpoint - tension (N)",
                origin="/sets",
                contents=[f"/{set_path(s)}/error" for s in sids],
            ),
        )
    ]
    if membrane:
        fleet_views.append(
            rrb.Horizontal(
                rrb.Spatial2DView(
                    name="Membrane major stress", origin="/membrane", contents=["/membrane/stress"]
                ),
                rrb.Spatial2DView(
                    name="Wrinkle map", origin="/membrane", contents=["/membrane/wrinkles"]
                ),
                rrb.TimeSeriesView(
                    name="Wrinkled fraction",
                    origin="/membrane",
                    contents=[
                        "/membrane/wrinkled_fraction",
                        "/membrane/interior_wrinkled_fraction",
                        "/membrane/edge_wrinkled_fraction",
                    ],
                ),
            )
        )
    fleet_views.append(rrb.TextLogView(name="Events", origin="/events"))
    tabs = [rrb.Vertical(*fleet_views, name="Fleet", row_shares=[3, 2, 1][: len(fleet_views)])]
    hyst_range = rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-30.0),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    for s in sids:
        b = f"/{set_path(s)}"
        tabs.append(
            rrb.Grid(
                rrb.TimeSeriesView(
                    name=f"Set {s}: setpoint vs tension (N)",
                    origin=b,
                    contents=[f"{b}/setpoint", f"{b}/tension"],
                ),
                rrb.TimeSeriesView(
                    name=f"Set {s}: voltage, FF and FB parts (V)",
                    origin=b,
                    contents=[f"{b}/voltage", f"{b}/u_ff", f"{b}/u_fb"],
                ),
                rrb.Spatial2DView(
                    name=f"Set {s}: hysteresis (x: V, y: -N, last 30 s)",
                    origin=b,
                    contents=[f"{b}/hysteresis"],
                    time_ranges=[hyst_range],
                ),
                rrb.TimeSeriesView(
                    name=f"Set {s}: temperature (°C)", origin=b, contents=[f"{b}/temperature"]
                ),
                name=f"Set {s}",
                grid_columns=2,
            )
        )
    return rrb.Blueprint(
        rrb.Tabs(*tabs),
        rrb.TimePanel(timeline=TIMELINE, play_state="paused"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
