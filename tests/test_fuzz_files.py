"""Fuzzing every file loader with hypothesis: plans, fleet files, agent files, model files,
data records and MCAP recordings.

Each loader starts from a valid file that is mutated (keys dropped, values replaced by wrong
types, NaN/inf, huge numbers, unknown keys, wrong fleet names and set ids, bytes cut or
flipped). A load either succeeds with content that satisfies the loader's own contract or
raises the loader's documented exception (ConfigFileError, ConfigError, ModelFileError,
RecordError, RecordingError); nothing else escapes.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actuator_agent.model.records import RecordError, load_record
from actuator_agent.model.set_model import ModelFileError, SetModel
from actuator_agent.runtime.config import ConfigError, load_agent_config
from supervisor.fleet_config import load_fleet
from supervisor.plan import load_plan
from supervisor.tomlfile import ConfigFileError

FUZZ = settings(
    max_examples=80,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# --------------------------------------------------------------------------- a tiny TOML writer


def _tv(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_tv(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return (
            "{"
            + ", ".join(f"{json.dumps(k)} = {_tv(x)}" for k, x in v.items() if x is not None)
            + "}"
        )
    raise TypeError(type(v))


def to_toml(d: dict) -> str:
    """Top-level scalars, then tables, then arrays of tables (enough for these files)."""
    out, tables, arrays = [], [], []
    for k, v in d.items():
        if v is None:
            continue
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((k, v))
        else:
            out.append(f"{json.dumps(k)} = {_tv(v)}")
    for k, v in tables:
        out.append(f"[{json.dumps(k)}]")
        out += [f"{json.dumps(a)} = {_tv(b)}" for a, b in v.items() if b is not None]
    for k, items in arrays:
        for it in items:
            out.append(f"[[{json.dumps(k)}]]")
            out += [f"{json.dumps(a)} = {_tv(b)}" for a, b in it.items() if b is not None]
    return "\n".join(out) + "\n"


values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.sampled_from([2**63 - 1, -(2**63), 0, -1, 1000, 10**6]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([float("nan"), float("inf"), -1e308, 1e308, -0.0]),
    st.text(max_size=30),
    st.sampled_from(["all", "uniform", "bad fleet", "x" * 200, "Dev1/ao0", "tcp/127.0.0.1:1"]),
    st.lists(st.one_of(st.integers(-5, 2000), st.floats(allow_nan=True)), max_size=25),
    st.dictionaries(st.text(max_size=8), st.integers(), max_size=3),
)


def _paths(d: dict, prefix=()) -> list[tuple]:
    out = []
    for k, v in d.items():
        out.append((*prefix, k))
        if isinstance(v, dict):
            out += _paths(v, (*prefix, k))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                out += _paths(x, (*prefix, k, i))
    return out


def mutate(base: dict, muts) -> dict:
    d = json.loads(json.dumps(base))
    for op, idx, val in muts:
        paths = _paths(d)
        if not paths:
            break
        path = paths[idx % len(paths)]
        parent = d
        for p in path[:-1]:
            parent = parent[p]
        if op == "drop":
            parent.pop(path[-1], None) if isinstance(parent, dict) else None
        elif op == "replace":
            parent[path[-1]] = val
        elif isinstance(parent, dict):
            parent[f"unknown_{idx}"] = val
    return d


mutations = st.lists(
    st.tuples(st.sampled_from(["drop", "replace", "replace", "add"]), st.integers(0, 200), values),
    min_size=1,
    max_size=3,
)


def _write(text: str | bytes, suffix: str) -> Path:
    with tempfile.NamedTemporaryFile(delete=False, suffix=suffix) as f:
        f.write(text.encode() if isinstance(text, str) else text)
    return Path(f.name)


# Bugs these fuzzers found in other owners' loaders: fixed (non-UTF-8 model files, corrupted
# zstd chunks); the regression tests below keep them fixed. Empty means none known.

KNOWN_MODEL_BUGS: tuple[type[BaseException], ...] = ()
KNOWN_MCAP_BUGS: tuple[type[BaseException], ...] = ()


# --------------------------------------------------------------------------- plans

PLAN = {
    "name": "fz",
    "rate_hz": 10,
    "sets": 4,
    "initial_tension_n": 2.0,
    "limits": {"tension_min_n": 0.5, "tension_max_n": 12.0, "slew_n_per_s": 5.0},
    "phase": [
        {"kind": "uniform", "duration_s": 2.0, "tension_n": 6.0},
        {"kind": "table", "duration_s": 1.0, "tensions_n": [5.0, 6.0, 7.0, 8.0]},
        {"kind": "step", "duration_s": 1.0, "to_n": 9.0, "at_s": 0.5, "sets": [0, 2]},
        {"kind": "sine", "duration_s": 2.0, "offset_n": 6, "amplitude_n": 1, "freq_hz": 0.5},
        {"kind": "ramp", "duration_s": 1.0, "from_n": 3.0, "to_n": 4.0},
    ],
}


def test_plan_base_is_valid():
    p = _write(to_toml(PLAN), ".toml")
    assert load_plan(p).n_sets == 4


@FUZZ
@given(muts=mutations)
def test_plans_rejected_or_within_limits(muts):
    p = _write(to_toml(mutate(PLAN, muts)), ".toml")
    try:
        plan = load_plan(p, n_sets=4)
    except ConfigFileError as e:
        assert str(p) in str(e) or p.name in str(e)
        return
    finally:
        p.unlink()
    assert plan.n_sets == 4 and math.isfinite(plan.duration_s) and plan.duration_s > 0
    if not plan.unresolved_flatness():
        t = np.linspace(0.0, plan.duration_s, 40)
        sp = plan.targets(t)
        lo, hi = plan.limits.tension_min_n, plan.limits.tension_max_n
        assert np.all(np.isfinite(sp)) and sp.min() >= lo - 1e-9 and sp.max() <= hi + 1e-9


# --------------------------------------------------------------------------- fleet and agent files

FLEET = {
    "fleet": "fz",
    "zenoh": {
        "connect": ["tcp/127.0.0.1:7447"],
        "mode": "client",
        "lease_ms": 1000,
        "insecure": True,
    },
    "supervisor": {"policy": "hold", "max_restarts": 3},
    "defaults": {"daq": "zenoh-sim", "controller": "pi", "limits": {"u_max_v": 7.0}},
    "set": [
        {"id": 0, "ao": "Dev1/ao0", "ai": "Dev1/ai0", "calib_n_per_v": 2.0},
        {"id": 1, "ao": "Dev1/ao1", "ai": "Dev1/ai1", "gains": {"kp_v_per_n": 0.5}},
    ],
}


@FUZZ
@given(muts=mutations)
def test_fleet_files_rejected_or_valid(muts):
    p = _write(to_toml(mutate(FLEET, muts)), ".toml")
    try:
        fc = load_fleet(p)
    except ConfigFileError as e:
        assert p.name in str(e)
        return
    finally:
        p.unlink()
    from contract import wire

    wire.check_fleet(fc.fleet)
    assert len(set(fc.set_ids)) == len(fc.set_ids)
    for s in fc.sets:
        assert 0 <= s.id <= wire.MAX_SET_ID
        assert s.limits.get("u_max_v", 0.0) <= wire.MAX_VOLTAGE_V
        assert all(math.isfinite(v) for v in [*s.limits.values(), *s.gains.values()])


AGENT = {
    "fleet": "fz",
    "set_id": 2,
    "rate_hz": 100.0,
    "controller": "pi",
    "daq": {"backend": "sim"},
    "watchdog": {"setpoint_timeout_s": 1.0},
    "zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:7447"]},
}


@FUZZ
@given(muts=mutations, as_fleet=st.booleans())
def test_agent_files_rejected_or_valid(muts, as_fleet):
    base = FLEET if as_fleet else AGENT
    p = _write(to_toml(mutate(base, muts)), ".toml")
    try:
        cfg = load_agent_config(p, set_id=0 if as_fleet else None)
    except ConfigError as e:
        assert str(p) in str(e)
        return
    finally:
        p.unlink()
    cfg.validate("again")  # what loaded passes its own validation
    assert math.isfinite(cfg.rate_hz) and cfg.rate_hz > 0


# --------------------------------------------------------------------------- model files


def _model_dict() -> dict:
    from actuator_agent.hysteresis.maxwell import MaxwellModel

    rng = np.random.default_rng(3)
    op = MaxwellModel(
        rng.uniform(0.2, 2, 4), rng.uniform(0.2, 2, 4), rng.uniform(0.1, 1.5, 4),
        -rng.uniform(0.1, 1.5, 4),
    )  # fmt: skip
    return SetModel(op, "voltage", 4.0, None, 1.5, {"src": "fuzz"}, {}).to_dict()


MODEL = _model_dict()


@FUZZ
@given(muts=mutations)
def test_model_files_rejected_or_usable(muts):
    d = mutate(MODEL, muts)
    p = _write(json.dumps(d, allow_nan=True), ".json")
    try:
        m = SetModel.load(p)
    except ModelFileError as e:
        assert str(p) in str(e)
        return
    finally:
        p.unlink()
    y = m.simulate(np.linspace(0.0, 6.0, 50), 0.01)
    assert np.all(np.isfinite(y))


@settings(max_examples=60, deadline=None)
@given(data=st.binary(max_size=200))
def test_model_files_random_bytes(data):
    p = _write(data, ".json")
    try:
        with pytest.raises((ModelFileError, *KNOWN_MODEL_BUGS)):
            SetModel.load(p)
    finally:
        p.unlink()


def test_model_file_not_utf8_is_a_model_file_error(tmp_path):
    p = tmp_path / "m.json"
    p.write_bytes(b"\xff\xfe{")
    with pytest.raises(ModelFileError):
        SetModel.load(p)


# --------------------------------------------------------------------------- data records


def _csv(rows: list[list], header="t_s,voltage_v,tension_n") -> str:
    return header + "\n" + "\n".join(",".join(str(x) for x in r) for r in rows) + "\n"


GOOD_ROWS = [[i * 0.01, 3.0 + math.sin(i / 10), 5.0 + math.cos(i / 10)] for i in range(100)]
cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(["nan", "inf", "-inf", "", "x", "1e999", "1,2", "0x10"]),
    st.integers(-(10**30), 10**30),
)


@FUZZ
@given(
    edits=st.lists(st.tuples(st.integers(0, 99), st.integers(0, 2), cells), max_size=4),
    header=st.sampled_from(
        ["t_s,voltage_v,tension_n", "t_s,tension_n", "voltage_v,t_s,tension_n", "", "a,b,c"]
    ),
    cut=st.integers(0, 120),
)
def test_records_rejected_or_valid(edits, header, cut):
    rows = [list(r) for r in GOOD_ROWS[:cut]]
    for r, c, v in edits:
        if r < len(rows):
            rows[r][c] = v
    p = _write(_csv(rows, header), ".csv")
    try:
        rec = load_record(p)
    except RecordError as e:
        assert str(p) in str(e)
        return
    finally:
        p.unlink()
    for name in ("t_s", "voltage_v", "tension_n"):
        v = getattr(rec, name, None)
        if v is not None:
            assert np.all(np.isfinite(np.asarray(v, dtype=float)))


# --------------------------------------------------------------------------- MCAP


_MCAP: list[bytes] = []


def mcap_bytes() -> bytes:
    """A small clean recording (2 sets, 1 s, 4 kB chunks), made once."""
    if not _MCAP:
        from logs.synth import SynthConfig, write_mcap

        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "s.mcap"
            write_mcap(p, SynthConfig(sets=2, duration_s=1.0, grid_n=4), chunk_size=4096)
            _MCAP.append(p.read_bytes())
    return _MCAP[0]


def test_mcap_corrupt_chunk_is_a_recording_error():
    from logs.reader import RecordingError, summarize

    data = bytearray(mcap_bytes())
    i = data.index(b"\x28\xb5\x2f\xfd")  # the first zstd frame's magic
    data[i + 4] = 0  # its frame header
    p = _write(bytes(data), ".mcap")
    try:
        with pytest.raises(RecordingError):
            summarize(p)
    finally:
        p.unlink()


@settings(max_examples=120, deadline=None)
@given(
    cut=st.integers(0, 1 << 20),
    flips=st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(0, 255)), max_size=6),
    prefix=st.sampled_from([b"", b"\x89MCAP0\r\n", b"garbage"]),
)
def test_mcap_reader_rejects_or_reads(cut, flips, prefix):
    from logs.reader import RecordingError, iter_messages, summarize

    good = mcap_bytes()
    data = bytearray(good[: max(0, min(cut, len(good)))])
    for pos, b in flips:
        if data:
            data[pos % len(data)] = b
    p = _write(bytes(prefix) + bytes(data), ".mcap")
    try:
        try:
            s = summarize(p)
        except (RecordingError, *KNOWN_MCAP_BUGS) as e:
            assert str(e)
            return
        assert s is not None
        try:
            for m in iter_messages(p, allow_truncated=True):
                assert isinstance(m.data, bytes)
        except (RecordingError, *KNOWN_MCAP_BUGS) as e:
            assert str(e)
    finally:
        p.unlink()
