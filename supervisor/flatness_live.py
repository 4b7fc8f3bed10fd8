"""The flatness loop in a running supervisor: sensor frames over zenoh, compute off the stream.

:class:`LiveFlatness` subscribes to ``sma/<fleet>/membrane/sense``, keeps a short history of
the sets' measured tensions (from the agents' State, by sample time) and runs
:class:`supervisor.flatness_feedback.FlatnessFeedback` in a helper thread, one frame at a
time, so the setpoint stream never waits for an estimate or a re-plan. The runner asks
:meth:`LiveFlatness.targets` each tick; until the loop's model is built (the unit and basis
fields: from the disk cache, or a few seconds of solves the first time) it gets None and
holds. Every estimate and decision goes out as a supervisor event through the client.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from contract import wire
from contract.wire import MembraneSense
from supervisor.flatness_feedback import FeedbackConfig, FeedbackModel, FlatnessFeedback

_MODEL: dict[str, FeedbackModel] = {}
_MODEL_LOCK = threading.Lock()


def default_model() -> FeedbackModel:
    """The loop's model on the default film (built once per process, cached on disk)."""
    with _MODEL_LOCK:
        if "default" not in _MODEL:
            from supervisor.flatness import default_membrane

            _MODEL["default"] = FeedbackModel(default_membrane())
        return _MODEL["default"]


class LiveFlatness:
    """One flatness-feedback phase against a live fleet (module doc)."""

    def __init__(
        self,
        client: Any,
        cfg: FeedbackConfig,
        initial_n: np.ndarray,
        set_ids: list[int],
        model_factory=None,
    ) -> None:
        self.client = client
        self.cfg = cfg
        self.set_ids = list(set_ids)
        self.n_sets = len(initial_n)
        self._initial = np.asarray(initial_n, dtype=float).copy()
        self._frames: queue.Queue[MembraneSense | None] = queue.Queue(maxsize=8)
        self._hist: deque[tuple[int, np.ndarray]] = deque(maxlen=400)
        self._lock = threading.Lock()
        self._targets: np.ndarray | None = None
        self.loop: FlatnessFeedback | None = None
        self.bad_frames = 0
        self.frames = 0
        self.error: str | None = None
        self._stop = threading.Event()
        self._model_factory = model_factory
        self._sub = client.session.declare_subscriber(
            wire.membrane_sense_key(client.fleet), self._on_sense
        )
        self._thread = threading.Thread(target=self._run, name="flatness-feedback", daemon=True)
        self._thread.start()

    # ----------------------------------------------------------------- inputs

    def _on_sense(self, sample: Any) -> None:
        try:
            frame = wire.decode("membrane_sense", sample.payload.to_bytes())
        except wire.WireError:
            self.bad_frames += 1
            return
        try:
            self._frames.put_nowait(frame)
        except queue.Full:  # the loop is behind: the newest frame matters, drop the oldest
            try:
                self._frames.get_nowait()
            except queue.Empty:
                pass
            self._frames.put_nowait(frame)

    def record_tensions(self) -> None:
        """Sample the sets' measured tensions from the view (the runner calls this per tick)."""
        view = self.client.view
        t = np.full(self.n_sets, np.nan)
        t_ns = 0
        for sid in self.set_ids:
            st = view.status(sid).state
            if st is not None:
                t[sid] = st.tension_n
                t_ns = max(t_ns, int(st.t_ns))
        if t_ns:
            with self._lock:
                self._hist.append((t_ns, t))

    def _tensions_at(self, t_ns: int) -> np.ndarray | None:
        with self._lock:
            if not self._hist:
                return None
            return min(self._hist, key=lambda h: abs(h[0] - t_ns))[1].copy()

    # ----------------------------------------------------------------- the loop thread

    def _emit(self, kind: str, message: str, level: str, detail: dict) -> None:
        try:
            self.client.event(kind, message, level=level, detail=detail)
        except Exception:  # telemetry never breaks control
            pass

    def _run(self) -> None:
        try:
            model = (self._model_factory or default_model)()
            if model.n_sets != self.n_sets:
                raise ValueError(f"the film model holds {model.n_sets} sets, not {self.n_sets}")
            self.loop = FlatnessFeedback(model, self.cfg, self._initial, emit=self._emit)
        except Exception as e:
            self.error = repr(e)[:500]
            self._emit("flatness_failed", f"flatness feedback: {self.error}", "error", {})
            return
        with self._lock:
            self._targets = self.loop.setpoints_n.copy()
        while not self._stop.is_set():
            try:
                frame = self._frames.get(timeout=0.2)
            except queue.Empty:
                frame = None
            now_s = time.time_ns() * 1e-9
            if frame is None:
                self.loop.tick(now_s)
                continue
            tens = self._tensions_at(frame.t_ns)
            if tens is None:
                continue
            tens = np.where(np.isfinite(tens), tens, self.loop.setpoints_n)  # missing State
            self.loop.on_frame(frame, tens, now_s)
            self.frames += 1
            with self._lock:
                self._targets = self.loop.setpoints_n.copy()

    # ----------------------------------------------------------------- outputs

    def targets(self) -> np.ndarray | None:
        """The loop's current setpoints (None until its model is ready)."""
        self.record_tensions()
        with self._lock:
            return None if self._targets is None else self._targets.copy()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        try:
            self._sub.undeclare()
        except Exception:
            pass


def for_phase(runner: Any, phase: Any) -> LiveFlatness:
    """The runner's factory for a ``flatness-feedback`` phase: its range, mean and step bound,
    the plan's slew limit, starting from the setpoints the runner holds."""
    lim = runner.plan.flatness_limits(phase)
    p = phase.params
    kw = {}
    if "max_step_n" in p:
        kw["max_step_n"] = float(p["max_step_n"])
    cfg = FeedbackConfig(
        tension_min_n=lim.tension_min_n,
        tension_max_n=lim.tension_max_n,
        mean_tension_n=p.get("mean_tension_n"),
        slew_n_per_s=lim.slew_n_per_s,
        **kw,
    )
    return LiveFlatness(runner.client, cfg, runner.setpoints_n.copy(), runner.set_ids)


def feedback_plan(plan: Any) -> Any:
    """``plan`` with every ``flatness`` phase run as ``flatness-feedback`` (``run
    --flatness-feedback``): its disturbance and precomputed tensions dropped, its range and
    mean kept. Dead-set phases stay as they are (a lost set is not a film disturbance)."""
    for ph in plan.phases:
        if ph.kind != "flatness" or ph.dead_sets():
            continue
        ph.kind = "flatness-feedback"
        keep = ("mean_tension_n", "min_tension_n", "max_tension_n")
        ph.params = {k: v for k, v in ph.params.items() if k in keep}
    return plan
