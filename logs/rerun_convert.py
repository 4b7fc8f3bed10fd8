"""Turn recorded (or live) fleet columns into a rerun recording with an engineer's blueprint.

Everything is sent with ``rr.send_columns`` (one call per series), because per-sample
``rr.log`` manages about 20k samples/s. Entity layout (timeline ``time`` = the sender's t_ns;
``log_time`` is rerun's own and must not be used):

- ``sets/set_NN/{setpoint,tension,error,voltage,u_ff,u_fb,temperature,mode}`` scalars
- ``sets/set_NN/hysteresis`` 2D points (voltage, -tension), one batch per second of data
- ``membrane/{stress,wrinkles}`` images, ``membrane/wrinkled_fraction`` scalars
- ``events/set_NN`` and ``events/supervisor`` text logs
- ``markers/{phase,trip,fault,supervisor}`` points at 0 on the time axis of the fleet plots
- ``membrane/*_legend`` static colour scales (with units) beside the maps

Each set has one colour (logs.palette, the report's too) in every panel. A pause of the State
stream longer than ``GAP_S`` is a recursive Clear on the set, so the viewer draws a gap, not a
line across the outage. The maps use one fixed scale per recording (a colour means the same
stress all run): viridis for taut film, a slack colour, and the edge band outlined.

The blueprint has a fleet tab (all tensions and errors, the worst sets, the membrane maps, the
event log) and a tab per set (setpoint vs tension, the applied command on its own 0-7 V axis,
the FF and FB parts on a second panel, the hysteresis loop). The time panel follows the end of
the data, where every map has its latest image (the start has none).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from contract import wire
from logs.columns import Loaded, Table
from logs.palette import SETPOINT_COLOR, set_color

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


GAP_S = 0.5  # a State stream pausing longer than this is an outage: drawn as a gap
U_AXIS_V = (-0.2, 7.5)  # the applied command: the output stage's [0, 7] V
PARTS_AXIS_V = (-5.0, 10.0)  # FF / FB parts: the pre-clamp cubic term's spikes go off-scale
PART_COLORS = {"u_ff": (255, 127, 14), "u_fb": (148, 103, 189)}


def series_color(set_id: int, leaf: str) -> tuple[int, int, int]:
    """The colour of one series: the set's colour, except setpoint (grey) and the FF/FB parts."""
    if leaf == "setpoint":
        return SETPOINT_COLOR
    return PART_COLORS.get(leaf, set_color(set_id))


def send_series_styles(rec: rr.RecordingStream, set_ids: Iterable[int]) -> None:
    """Static names and colours of every per-set series (one colour per set, logs.palette)."""
    for sid in set_ids:
        base = set_path(sid)
        for leaf in STATE_SERIES:
            rr.log(
                f"{base}/{leaf}",
                rr.SeriesLines(names=f"{leaf} {sid}", colors=[series_color(sid, leaf)]),
                static=True,
                recording=rec,
            )
        rr.log(
            f"{base}/hysteresis",
            rr.Points2D.from_fields(radii=0.02, colors=[set_color(sid)]),
            static=True,
            recording=rec,
        )


def gap_times(t_ns: np.ndarray, prev_t_ns: int | None = None, gap_s: float = GAP_S) -> np.ndarray:
    """Times (1 ns after the last sample before each pause longer than ``gap_s``) at which a
    set's series are cleared so the viewer breaks its lines; ``prev_t_ns`` is the last sample
    sent before ``t_ns`` (streamed pieces)."""
    t = np.asarray(t_ns, np.int64)
    if prev_t_ns is not None:
        t = np.concatenate([[prev_t_ns], t])
    g = int(gap_s * 1e9)
    i = np.flatnonzero(np.diff(t) > g)
    return t[i] + 1


def send_gaps(rec: rr.RecordingStream, set_id: int, times_ns: np.ndarray) -> int:
    """Recursive Clears on the set at ``times_ns`` (rerun draws a discontinuity there)."""
    if times_ns.size == 0:
        return 0
    rr.send_columns(
        set_path(set_id),
        indexes=[_time(times_ns)],
        columns=rr.Clear.columns(is_recursive=[True] * int(times_ns.size)),
        recording=rec,
    )
    return int(times_ns.size)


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
    prev_t_ns: int | None = None,
) -> int:
    """Send one set's State columns (t_ns, setpoint_n, tension_n, ...); returns samples sent.

    Sent in pieces of about ``piece_rows`` rows cut at hysteresis window ends: rerun 0.41
    encodes many 32k-row chunks ~4x faster than one chunk per series of an hour (measured:
    20 sets x 360k rows, 17.5 s as 1 chunk per series, 3.9-4.8 s in 10k-90k-row pieces).
    Hysteresis windows count from ``t0_ns`` (default: the first sample). Pauses longer than
    ``GAP_S`` (from ``prev_t_ns``, the last sample sent before, too) become gaps.
    """
    t = cols["t_ns"]
    if t.shape[0] == 0:
        return 0
    if np.any(t[1:] < t[:-1]):
        order = np.argsort(t, kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        t = cols["t_ns"]
    base = set_path(set_id)
    send_gaps(rec, set_id, gap_times(t, prev_t_ns))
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
        self.last_t_ns: dict[int, int] = {}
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
                self.rec,
                set_id,
                {k: v[:cut] for k, v in cols.items()},
                t0_ns=t0,
                prev_t_ns=self.last_t_ns.get(set_id),
            )
            self.last_t_ns[set_id] = int(t[cut - 1])

    def finish(self) -> int:
        """Send what is held; returns the samples sent in total."""
        for sid, cols in sorted(self.held.items()):
            self.samples += send_state(
                self.rec, sid, cols, t0_ns=self.t0_ns[sid], prev_t_ns=self.last_t_ns.get(sid)
            )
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


EDGE_BAND = 0.1  # share of the side on each edge (sim.membrane: interior_fraction 0.8)
SLACK_SHARE = 0.02  # major stress below this share of the scale: slack film
SLACK_COLOR = (200, 30, 60)
WRINKLE_COLORS = {  # (region, state) -> RGB; wrinkled cells are shaded by their share
    ("interior", "taut"): (225, 225, 225),
    ("edge", "taut"): (150, 185, 225),
    ("interior", "wrinkled"): (215, 30, 40),
    ("edge", "wrinkled"): (250, 150, 20),
}


@dataclass
class MapScale:
    """The stress scale of the maps (Pa at the top of the colour bar); it only grows, so a
    colour keeps its meaning while a live view runs."""

    hi_pa: float = 0.0
    legend_n: int = 0  # grid size the legends were last sent for (0: not yet)

    def update(self, grids: np.ndarray) -> bool:
        """Widen to the 99th percentile of ``grids``; True if the scale changed."""
        v = np.asarray(grids, float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return False
        hi = float(np.percentile(v, 99))
        hi = _nice(hi) if hi > 0 else 1.0
        if hi > self.hi_pa:
            self.hi_pa = hi
            return True
        return False


def _nice(x: float) -> float:
    """The next 'round' number >= x (1, 2, 2.5, 5 x 10^k) for a readable scale."""
    k = 10.0 ** math.floor(math.log10(x))
    return next(m * k for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * k >= x)


def edge_mask(n: int) -> np.ndarray:
    """(n, n) True in the edge band."""
    b = max(1, round(EDGE_BAND * n))
    m = np.ones((n, n), bool)
    m[b : n - b, b : n - b] = False
    return m


def stress_rgb(grids: np.ndarray, hi_pa: float) -> np.ndarray:
    """(k, n, n, 3): viridis over [0, hi_pa] for taut film, SLACK_COLOR where the major stress
    is below SLACK_SHARE of the scale, matplotlib's 'bad' colour for NaN."""
    a = np.asarray(grids, float)
    table, bad = _lut("viridis")
    x = np.clip(np.nan_to_num(a / hi_pa, nan=0.0), 0.0, 1.0)
    out = table[np.minimum((x * table.shape[0]).astype(np.intp), table.shape[0] - 1)]
    out[np.nan_to_num(a, nan=np.inf) < SLACK_SHARE * hi_pa] = SLACK_COLOR
    out[np.isnan(a)] = bad
    return out


def wrinkle_rgb(grids: np.ndarray) -> np.ndarray:
    """(k, n, n, 3): taut cells light (edge band tinted blue), wrinkled cells shaded towards
    red (interior) or orange (edge band) by the wrinkled share of the cell."""
    w = np.clip(np.nan_to_num(np.asarray(grids, float)), 0.0, 1.0)
    n = w.shape[-1]
    edge = edge_mask(n)
    taut = np.where(
        edge[..., None],
        np.array(WRINKLE_COLORS[("edge", "taut")], float),
        np.array(WRINKLE_COLORS[("interior", "taut")], float),
    )
    wr = np.where(
        edge[..., None],
        np.array(WRINKLE_COLORS[("edge", "wrinkled")], float),
        np.array(WRINKLE_COLORS[("interior", "wrinkled")], float),
    )
    s = np.sqrt(w)[..., None]  # a small share still shows
    return (taut * (1 - s) + wr * s).astype(np.uint8)


def send_map_legends(rec: rr.RecordingStream, n: int, hi_pa: float) -> None:
    """Static colour scales beside the maps (with units) and the edge band's outline.

    Labels keep their size on screen whatever the zoom, so they are spaced by fractions of the
    map (at least a fifth of its height apart): they stay apart however small the panel. The
    titles are the views' names. A label is centred on its point, so the points sit about
    half a label's width right of the swatches."""
    bar = 16
    u = n / 32  # swatch width
    x0 = n + u
    table, _ = _lut("viridis")
    cols = [tuple(int(c) for c in table[min(int((k + 0.5) / bar * 256), 255)]) for k in range(bar)]
    top, span = 0.0, 0.7 * n  # the bar: top = the scale's maximum, bottom = 0
    h = span / bar
    slack_y = 0.9 * n
    rr.log(
        "membrane/stress_legend/bar",
        rr.Boxes2D(
            mins=[(x0, top + span - (k + 1) * h) for k in range(bar)] + [(x0, slack_y)],
            sizes=[(1.5 * u, h)] * bar + [(1.5 * u, 0.1 * n)],
            colors=[*cols, SLACK_COLOR],
            radii=0.01,
        ),
        static=True,
        recording=rec,
    )
    mpa = hi_pa / 1e6
    lx = x0 + 2 * u + 0.35 * n  # rerun centres a label on its point: half a label's width
    rr.log(
        "membrane/stress_legend/labels",
        rr.Points2D(
            [(lx, top), (lx, top + span / 2), (lx, top + span), (lx, slack_y + 0.05 * n)],
            radii=0.05,
            colors=[(120, 120, 120)],
            labels=[f"{mpa:g} MPa (taut)", f"{mpa / 2:g} MPa", "0 MPa",
                    f"slack (< {100 * SLACK_SHARE:g} % of scale)"],
            show_labels=True,
        ),
        static=True,
        recording=rec,
    )  # fmt: skip
    keys = list(WRINKLE_COLORS)
    step = n / len(keys)
    rr.log(
        "membrane/wrinkle_legend/bar",
        rr.Boxes2D(
            mins=[(x0, step * k + 0.25 * step) for k in range(len(keys))],
            sizes=[(1.5 * u, 0.5 * step)] * len(keys),
            colors=[WRINKLE_COLORS[k] for k in keys],
            radii=0.01,
        ),
        static=True,
        recording=rec,
    )
    rr.log(
        "membrane/wrinkle_legend/labels",
        rr.Points2D(
            [(lx, step * k + 0.5 * step) for k in range(len(keys))],
            radii=0.05,
            colors=[(120, 120, 120)],
            labels=[f"{st}, {'edge band' if reg == 'edge' else 'interior'}" for reg, st in keys],
            show_labels=True,
        ),
        static=True,
        recording=rec,
    )
    b = max(1, round(EDGE_BAND * n))
    rect = [(b, b), (n - b, b), (n - b, n - b), (b, n - b), (b, b)]
    for ent in ("membrane/stress_legend/edge_band", "membrane/wrinkle_legend/edge_band"):
        rr.log(
            ent,
            rr.LineStrips2D([rect], colors=[(255, 255, 255)], radii=0.15 * u),
            static=True,
            recording=rec,
        )


def send_membrane(
    rec: rr.RecordingStream, msgs: Sequence[wire.MembraneState], scale: MapScale | None = None
) -> int:
    """Wrinkled fraction as scalars (batched) and the stress / wrinkle maps as images, the
    stress on one scale (``scale``, widened to these maps; a new one if None)."""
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
    maps = [
        m
        for m in msgs
        if m.grid_n > 0
        and len(m.stress_grid_pa) == m.grid_n**2
        and len(m.wrinkle_grid) == m.grid_n**2
    ]
    if not maps:
        return len(msgs)
    scale = scale if scale is not None else MapScale()
    for n in sorted({m.grid_n for m in maps}):
        sel = [m for m in maps if m.grid_n == n]
        sg = np.array([m.stress_grid_pa for m in sel], float).reshape(-1, n, n)
        if scale.update(sg) or scale.legend_n != n:
            send_map_legends(rec, n, scale.hi_pa)
            scale.legend_n = n
        wg = np.array([m.wrinkle_grid for m in sel], float).reshape(-1, n, n)
        fmt = rr.components.ImageFormat(width=n, height=n, color_model="RGB", channel_datatype="U8")
        ts = _time(np.array([m.t_ns for m in sel], np.int64))
        for entity, imgs in (
            # one texel per cell: the 2D view magnifies images with the nearest filter
            ("membrane/stress", stress_rgb(sg, scale.hi_pa)),
            ("membrane/wrinkles", wrinkle_rgb(wg)),
        ):
            rr.send_columns(
                entity,
                indexes=[ts],
                columns=rr.Image.columns(
                    buffer=[img.tobytes() for img in imgs], format=[fmt] * len(sel)
                ),
                recording=rec,
            )
    return len(msgs)


MARKERS = {  # entity leaf -> (name, colour, shape)
    "phase": ("phase start", (240, 240, 240), "Diamond"),
    "trip": ("set tripped (safe/fault)", (230, 25, 75), "Down"),
    "fault": ("agent fault", (255, 165, 0), "Cross"),
    "supervisor": ("supervisor warning", (255, 225, 25), "Asterisk"),
}


def send_marker_styles(rec: rr.RecordingStream) -> None:
    for leaf, (name, color, shape) in MARKERS.items():
        rr.log(
            f"markers/{leaf}",
            rr.SeriesPoints(
                names=name,
                colors=[color],
                markers=[shape],
                marker_sizes=[5.0 if leaf == "phase" else 4.0],
            ),
            static=True,
            recording=rec,
        )


def marker_kind(msg: wire.Message) -> str | None:
    """Which time-axis marker an event gets (None: none)."""
    kind = getattr(msg, "kind", "")
    if isinstance(msg, wire.SupervisorEvent):
        if kind == "phase":
            return "phase"
        return "supervisor" if msg.level in ("warning", "error") else None
    if kind == "lifecycle" and (msg.detail or {}).get("to") in ("safe", "fault"):  # type: ignore[attr-defined]
        return "trip"
    if kind == "fault":
        return "fault"
    return None


def send_markers(rec: rr.RecordingStream, msgs: Sequence[wire.Message]) -> int:
    """Points at 0 on the fleet plots' time axis for phase starts, trips, faults and the
    supervisor's warnings (their text is in the event log at the same time)."""
    by: dict[str, list[int]] = {}
    for m in msgs:
        k = marker_kind(m)
        if k is not None:
            by.setdefault(k, []).append(m.t_ns)  # type: ignore[attr-defined]
    for leaf, ts in by.items():
        t = np.sort(np.array(ts, np.int64))
        rr.send_columns(
            f"markers/{leaf}",
            indexes=[_time(t)],
            columns=rr.Scalars.columns(scalars=np.zeros(t.size)),
            recording=rec,
        )
    return sum(len(v) for v in by.values())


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
    send_markers(rec, msgs)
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
    send_marker_styles(rec)
    scale = MapScale()
    for tab in loaded.by_type("membrane_state"):
        counts["membrane"] += send_membrane(rec, tab.messages, scale)
    for tab in loaded.by_type("event"):
        sid = tab.set_id  # None: the simulated plant's own events (sim/event)
        path = "events/sim" if sid is None else f"events/set_{sid:02d}"
        counts["events"] += send_events(rec, path, tab.messages)
    for tab in loaded.by_type("supervisor_event"):
        counts["events"] += send_events(rec, "events/supervisor", tab.messages)
    counts["flatness"] = send_flatness_feedback(
        rec,
        [m for tab in loaded.by_type("supervisor_event") for m in tab.messages],
        [m for tab in loaded.by_type("membrane_state") for m in tab.messages],
    )
    return counts


def flatness_ran(loaded: Loaded) -> bool:
    """Whether the recording holds the flatness loop's estimates or the demo's oracle series."""
    return any(
        m.kind in ("flatness_estimate", "flatness_oracle")
        for tab in loaded.by_type("supervisor_event")
        for m in tab.messages
    )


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


def worst_sets(loaded: Loaded, k: int = 4) -> list[int]:
    """The ``k`` sets with the largest tracking RMS (logs.tracking, over the active samples of
    the whole recording): the fleet tab's focus view."""
    from logs.report import phases_of, tracking_of

    states = loaded.set_tables("state")
    if not states:
        return []
    tmin = min(int(t.cols["t_ns"].min()) for t in states.values())
    tmax = max(int(t.cols["t_ns"].max()) for t in states.values())
    tr = tracking_of(phases_of(loaded, tmin, tmax))
    active = wire.MODES.index("active")
    for sid, tab in states.items():
        c = tab.cols
        tr.add(sid, c["t_ns"], c["tension_n"] - c["setpoint_n"], c["mode"] == active)
    ranked = sorted(((tr.rms_n(s) or 0.0, s) for s in states), reverse=True)
    return [s for _, s in ranked[:k]]


MARKER_CONTENTS = [f"/markers/{leaf}" for leaf in MARKERS]
# time series show the whole run, whatever the cursor (following opens it at the end)
WHOLE_RUN = rrb.VisibleTimeRange(
    TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
)


FLATNESS_CV_CONTENTS = [
    "/flatness/truth_cv",
    "/flatness/predicted_cv",
    "/flatness/oracle_cv",
    "/markers/phase",
]


def flatness_tab(legend: rrb.PlotLegend) -> rrb.Vertical:
    """The flatness loop against the truth (what :func:`send_flatness_feedback` logs)."""
    return rrb.Vertical(
        rrb.TimeSeriesView(
            name="Interior tension CV (0-1): truth, the loop's prediction, oracle",
            origin="/",
            contents=FLATNESS_CV_CONTENTS,
            plot_legend=legend,
            time_ranges=[WHOLE_RUN],
        ),
        rrb.TimeSeriesView(
            name="Estimated authority per set (0-1)",
            origin="/",
            contents=["/flatness/authority/**", "/markers/phase"],
            plot_legend=legend,
            time_ranges=[WHOLE_RUN],
        ),
        name="Flatness loop",
    )


def blueprint(
    set_ids: Sequence[int],
    membrane: bool = True,
    worst: Sequence[int] = (),
    flatness: bool = False,
) -> rrb.Blueprint:
    """Fleet overview tab + one tab per set (see the module docstring); with ``flatness`` a
    "Flatness loop" tab after the fleet's: the interior CV of the truth, the loop's prediction
    and the oracle on one plot, the loop's authority estimates on another."""
    sids = list(set_ids)
    legend = rrb.PlotLegend(corner="RightTop", visible=True)
    fleet_plots: list = [
        rrb.TimeSeriesView(
            name="Fleet tensions (N); markers: phase, trip, fault, supervisor",
            origin="/",
            contents=[f"/{set_path(s)}/tension" for s in sids] + MARKER_CONTENTS,
            plot_legend=legend,
            time_ranges=[WHOLE_RUN],
        ),
        rrb.TimeSeriesView(
            name="Fleet errors: setpoint - tension (N)",
            origin="/",
            contents=[f"/{set_path(s)}/error" for s in sids] + MARKER_CONTENTS,
            plot_legend=legend,
            time_ranges=[WHOLE_RUN],
        ),
    ]
    if worst:
        fleet_plots.append(
            rrb.TimeSeriesView(
                name=f"Worst {len(worst)} sets by RMS: {', '.join(map(str, worst))} (N)",
                origin="/",
                contents=[
                    f"/{set_path(s)}/{leaf}" for s in worst for leaf in ("setpoint", "tension")
                ]
                + MARKER_CONTENTS,
                plot_legend=legend,
                time_ranges=[WHOLE_RUN],
            )
        )
    fleet_views: list = [rrb.Horizontal(*fleet_plots)]
    if membrane:
        fleet_views.append(
            rrb.Horizontal(
                rrb.Spatial2DView(
                    name="Membrane major principal stress (MPa); outline: edge band",
                    origin="/membrane",
                    contents=["/membrane/stress", "/membrane/stress_legend/**"],
                ),
                rrb.Spatial2DView(
                    name="Wrinkle map, share per cell (outline: edge band)",
                    origin="/membrane",
                    contents=["/membrane/wrinkles", "/membrane/wrinkle_legend/**"],
                ),
                rrb.TimeSeriesView(
                    name="Wrinkled fraction (0-1)",
                    origin="/",
                    contents=[
                        "/membrane/wrinkled_fraction",
                        "/membrane/interior_wrinkled_fraction",
                        "/membrane/edge_wrinkled_fraction",
                        "/markers/phase",
                    ],
                    plot_legend=legend,
                    time_ranges=[WHOLE_RUN],
                ),
            )
        )
    fleet_views.append(rrb.TextLogView(name="Events", origin="/events"))
    tabs = [rrb.Vertical(*fleet_views, name="Fleet", row_shares=[3, 2, 1][: len(fleet_views)])]
    if flatness:
        tabs.append(flatness_tab(legend))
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
                    plot_legend=legend,
                    time_ranges=[WHOLE_RUN],
                ),
                rrb.TimeSeriesView(
                    name=f"Set {s}: applied command (V)",
                    origin=b,
                    contents=[f"{b}/voltage"],
                    axis_y=rrb.ScalarAxis(range=U_AXIS_V),
                    plot_legend=legend,
                    time_ranges=[WHOLE_RUN],
                ),
                rrb.TimeSeriesView(
                    name=f"Set {s}: FF and FB parts (V; pre-clamp spikes off-scale)",
                    origin=b,
                    contents=[f"{b}/u_ff", f"{b}/u_fb"],
                    axis_y=rrb.ScalarAxis(range=PARTS_AXIS_V),
                    plot_legend=legend,
                    time_ranges=[WHOLE_RUN],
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
        # follow the end of the data: the time series show the whole run, and the maps their
        # latest image (at the start of a recording there is none yet)
        rrb.TimePanel(timeline=TIMELINE, play_state="following"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
