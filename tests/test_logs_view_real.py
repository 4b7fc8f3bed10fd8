"""The rerun view of a real fleet run (sma-sim fleet, real agents, the recorder and the plan
runner, one agent killed mid-run): set colours, maps and legends at the opening time, outages
as gaps; checked through the .rrd's chunks and the blueprint, and rendered in headless
Chromium."""

from __future__ import annotations

import shutil
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import rrd_chunks, wait_for
from fleet_helpers import wait_agents_live

from contract.session import ZenohSettings, open_session
from logs import columns
from logs import rerun_convert as rc
from logs.cli import main as cli
from logs.palette import set_color

FLEET = "viewfleet"
SETS = (0, 1, 2, 3)
KILLED = 2
PLAN = """name = "view"
rate_hz = 10
sets = 4
initial_tension_n = 2.0
[limits]
tension_min_n = 0.5
tension_max_n = 8.0
slew_n_per_s = 5.0
[[phase]]
name = "uniform-3"
kind = "uniform"
duration_s = 8.0
tension_n = 3.0
[[phase]]
name = "step-4"
kind = "step"
duration_s = 8.0
at_s = 1.0
to_n = 4.0
"""


@pytest.fixture(scope="module")
def fleet_run(tmp_path_factory) -> Path:
    """A real recording: 8 simulated sets with the membrane, agents on 0-3 (2 SIGKILLed at plan
    time 2 s and started again: an outage of its start-up time), the plan runner as the supervisor."""
    import zenoh
    from conftest import Procs, free_port

    from contract.session import make_config
    from supervisor.client import SupervisorClient
    from supervisor.plan import load_plan
    from supervisor.runner import PlanRunner

    tmp = tmp_path_factory.mktemp("viewreal")
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp / "run.mcap"
    plan_file = tmp / "plan.toml"
    plan_file.write_text(PLAN)
    procs = Procs(tmp)
    router = zenoh.open(make_config(ZenohSettings(mode="router", connect=[], listen=[ep])))
    try:
        fleet = procs.start(
            "sma-sim", "fleet", "--fleet", FLEET, "--sets", "8", "--mesh-div", "20",
            "--connect", ep, name="fleet",
        )  # fmt: skip
        rec = procs.start("sma-logs", "record", "-o", str(out), "--fleet", FLEET, "--connect",
                          ep, "--plan", str(plan_file), name="rec")  # fmt: skip

        def agent(i: int):
            return procs.start(
                "sma-agent", "run", "--fleet", FLEET, "--set-id", str(i), "--daq",
                "zenoh-sim", "--controller", "pi-p3", "--connect", ep, name=f"agent{i}",
            )  # fmt: skip

        agents = {i: agent(i) for i in SETS}
        with open_session([ep]) as s:
            wait_agents_live(s, FLEET, len(SETS), procs, [fleet, rec, *agents.values()])
        wait_for(lambda: "recording" in procs.log(rec), 30, "the recorder to subscribe")
        plan = load_plan(plan_file, n_sets=4)
        with SupervisorClient(FLEET, SETS, ZenohSettings(connect=[ep])) as client:
            killed = {}

            def on_tick(r) -> None:
                if r.plan_t_s >= 2.0 and not killed:
                    agents[KILLED].send_signal(signal.SIGKILL)
                    killed["t"] = time.monotonic()
                if killed and "restarted" not in killed and time.monotonic() - killed["t"] > 0.5:
                    killed["restarted"] = agent(KILLED)

            runner = PlanRunner(plan, client, policy="continue", on_tick=on_tick)
            res = runner.run()
            assert res.plan_t_s >= 15.9, res.reason
        for i, a in agents.items():
            if i != KILLED:
                procs.stop(a, signal.SIGTERM, timeout_s=20)
        if "restarted" in killed:
            procs.stop(killed["restarted"], signal.SIGTERM, timeout_s=20)
        assert procs.stop(rec, signal.SIGINT, timeout_s=20) == 0, procs.log(rec)
        procs.stop(fleet, signal.SIGTERM, timeout_s=20)
    finally:
        procs.close()
        router.close()
    return out


def _values(batches: list, col: str) -> list:
    return [v for rb in batches if col in rb.schema.names for v in rb.column(col).to_pylist()]


def _times(batches: list, col: str) -> np.ndarray:
    ts = [rb.column("time").cast("int64").to_numpy() for rb in batches
          if col in rb.schema.names and "time" in rb.schema.names]  # fmt: skip
    return np.concatenate(ts) if ts else np.array([], np.int64)


@pytest.mark.processes
@pytest.mark.slow
def test_view_of_a_real_run_colours_maps_legends_gaps(fleet_run, tmp_path) -> None:
    rrd = tmp_path / "run.rrd"
    r = CliRunner().invoke(cli, ["view", str(fleet_run), "--save", str(rrd)])
    assert r.exit_code == 0, r.output
    ch = rrd_chunks(rrd)
    # 1. one colour per set, the palette's, the same on tension and error
    colours = {}
    for sid in SETS:
        for leaf in ("tension", "error"):
            (c,) = _values(ch[f"/sets/set_{sid:02d}/{leaf}"], "SeriesLines:colors")
            colours.setdefault(sid, set()).add(c[0] if isinstance(c, list) else c)
        assert len(colours[sid]) == 1
    assert len({next(iter(v)) for v in colours.values()}) == len(SETS)
    r0, g0, b0 = set_color(0)
    assert next(iter(colours[0])) == (r0 << 24) | (g0 << 16) | (b0 << 8) | 0xFF
    # 2. the view opens following the end of the data, where the maps have their latest image
    bp = rc.blueprint(list(SETS), True)
    assert str(bp.time_panel.play_state).lower().endswith("following")
    loaded = columns.load(fleet_run, types=("state", "membrane_state"))
    t_end = max(int(t.cols["t_ns"].max()) for t in loaded.set_tables("state").values())
    img_t = _times(ch["/membrane/stress"], "Image:buffer")
    assert img_t.size >= 2 and img_t.min() <= t_end  # a map exists at the opening time
    assert _times(ch["/membrane/wrinkles"], "Image:buffer").size == img_t.size
    # the stress images vary (one fixed scale: not a flat colour)
    buf = _values(ch["/membrane/stress"], "Image:buffer")[-1]
    assert len(np.unique(np.asarray(buf, np.uint8).reshape(-1, 3), axis=0)) > 3
    # 3. legends with units beside both maps, and the edge band outlined
    labels = _values(ch["/membrane/stress_legend/labels"], "Points2D:labels")[0]
    assert any("MPa" in x for x in labels) and any("slack" in x for x in labels)
    wl = _values(ch["/membrane/wrinkle_legend/labels"], "Points2D:labels")[0]
    assert any("edge band" in x for x in wl) and any("wrinkled" in x for x in wl)
    assert "/membrane/stress_legend/edge_band" in ch
    # 4. the killed agent's outage is a gap (a recursive Clear inside it), the others have none
    clears = _times(ch.get(f"/sets/set_{KILLED:02d}", []), "Clear:is_recursive")
    assert clears.size >= 1, sorted(ch)
    st = loaded.set_tables("state")[KILLED].cols["t_ns"]
    st = np.sort(st)
    big = np.flatnonzero(np.diff(st) > 1e9)
    assert big.size >= 1 and any(st[i] < c <= st[i + 1] for i in big for c in clears)
    for sid in SETS:
        if sid != KILLED:
            assert (
                f"/sets/set_{sid:02d}" not in ch
                or not _times(ch[f"/sets/set_{sid:02d}"], "Clear:is_recursive").size
            )
    # 5. phase markers on the time axis
    assert _times(ch["/markers/phase"], "Scalars:scalars").size == 2


@pytest.mark.browser
@pytest.mark.processes
@pytest.mark.slow
def test_view_of_a_real_run_renders_in_headless_chromium(fleet_run, tmp_path) -> None:
    chrome = shutil.which("chromium") or shutil.which("chromium-browser")
    if chrome is None:
        pytest.skip("no chromium installed (Debian: apt-get install chromium)")
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    from readme_screenshot import screenshot

    rrd = tmp_path / "run.rrd"
    assert CliRunner().invoke(cli, ["view", str(fleet_run), "--save", str(rrd)]).exit_code == 0
    png = tmp_path / "view.png"
    stats = screenshot(rrd, png, chrome=chrome, size=(1400, 850), wait_s=90.0,
                       min_series_pixels=300, settle_s=5.0, min_map_pixels=500)  # fmt: skip
    assert stats["distinct_colours"] > 200, stats
    # the sets' own colours are on screen, several of them (not one blue for all)
    assert stats["set_colours_seen"] >= 3, stats
    # the maps are drawn at the opening time: viridis / wrinkle-map pixels
    assert stats["map_pixels"] >= 500, stats
