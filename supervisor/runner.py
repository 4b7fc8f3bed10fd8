"""Run a plan on the fleet: stream setpoints at the plan rate, watch every set, apply a policy.

Each tick publishes every set's (slew-limited) setpoint with its sequence number. A set is
*down* when the fleet view reports it lost, or when it falls out of ``active`` after it was
armed (safe, fault). Live sets that are not active are re-armed (setpoint first, then ``arm``)
at most every ``rearm_every_s``, except after a loss of the supervisor itself: when this
process was stalled (hung, SIGSTOP) for ``stall_s`` or more, the agents have gone safe on
their own watchdog and, as the safety contract says, stay disarmed until an operator arms
them (``sma-supervisor arm``); the runner then holds them as down and never re-arms a set
that was not active when it woke up (issue 7: no jump back to a stale setpoint). Policy for
a down set:

- ``hold`` (default): outside flatness phases plan time stops and every set holds its
  setpoint until the set is back (or ``hold_timeout_s`` passes: abort); in flatness phases
  the plan continues and the remaining sets' setpoints are recomputed with the membrane model
  (``dead_sets``) to make up for the lost one;
- ``continue``: plan time runs on (flatness phases are recomputed as above);
- ``abort``: every set is disarmed and the run ends (exit code 1).

A recompute does without the sets whose link is lost, and without live sets only once they
have stayed down ``dead_after_s`` (a transient DAQ trip is re-armed within a tick or two);
with more than half the phase's sets down it is skipped and the setpoints hold. A cached
answer (the solver's ``cached`` method) is used at once; otherwise the solver runs in a
niced worker process (seconds) while the stream holds.
A SupervisorEvent ``kind="phase"`` with ``detail={name, index, t0_ns, ...}`` marks each phase
start (the report segments by it).
"""

from __future__ import annotations

import collections
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from logs.tracking import TrackingRms
from supervisor.client import SupervisorClient, now_ns
from supervisor.fleet_view import Change
from supervisor.plan import FlatnessSolver, Phase, Plan, SlewLimiter

POLICIES = ("hold", "continue", "abort")
EXIT_COMPLETED = 0
EXIT_ABORTED = 1
EXIT_DEGRADED = 3  # the plan ran to its end but some set was down at the end
RECOMPUTE_NICE = 10  # niceness increment of a flatness recompute worker process


@dataclass
class SetStats:
    """Tracking of one set over the run (from its State messages, sampled each tick)."""

    n: int = 0
    sum_sq_n2: float = 0.0
    max_abs_n: float = 0.0
    per_phase: dict[str, list[float]] = field(default_factory=dict)  # name -> [n, sum_sq]

    def add(self, phase: str, err_n: float) -> None:
        self.n += 1
        self.sum_sq_n2 += err_n * err_n
        self.max_abs_n = max(self.max_abs_n, abs(err_n))
        acc = self.per_phase.setdefault(phase, [0, 0.0])
        acc[0] += 1
        acc[1] += err_n * err_n

    @property
    def rms_n(self) -> float:
        return math.sqrt(self.sum_sq_n2 / self.n) if self.n else float("nan")

    def phase_rms_n(self, phase: str) -> float:
        n, s = self.per_phase.get(phase, (0, 0.0))
        return math.sqrt(s / n) if n else float("nan")


@dataclass
class RunResult:
    """How a run ended."""

    completed: bool
    exit_code: int
    reason: str
    plan_t_s: float
    wall_s: float
    down_at_end: list[int]
    stats: dict[int, SetStats]
    events: list[str]
    held_s: float = 0.0
    recomputes: int = 0
    late_ticks: int = 0
    tracking: TrackingRms | None = None  # the RMS the report computes too (logs.tracking)


@dataclass
class _Tick:
    """The plan loop's own clock: plan time, time held, late ticks and the pacing."""

    plan_t: float = 0.0
    held_s: float = 0.0
    hold_since: float | None = None
    late: int = 0
    next_tick: float = 0.0
    last_loop: float = 0.0


class PlanRunner:
    """Streams one plan to the fleet through a SupervisorClient."""

    def __init__(
        self,
        plan: Plan,
        client: SupervisorClient,
        *,
        policy: str = "hold",
        hold_timeout_s: float = 30.0,
        flatness_solver: FlatnessSolver | None = None,
        arm: bool = True,
        disarm_at_end: bool = True,
        start_timeout_s: float = 30.0,
        rearm_every_s: float = 2.0,
        stall_s: float = 1.0,
        dead_after_s: float = 1.0,
        on_tick: Callable[[PlanRunner], None] | None = None,
        log: Callable[[str], None] | None = None,
        set_ids: list[int] | None = None,
        flatness_feedback: Callable[[PlanRunner, Phase], Any] | None = None,
    ) -> None:
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {', '.join(POLICIES)}, got {policy!r}")
        self.plan = plan
        self.client = client
        self.policy = policy
        self.hold_timeout_s = hold_timeout_s
        self.solver = flatness_solver
        self.arm = arm
        self.disarm_at_end = disarm_at_end
        self.start_timeout_s = start_timeout_s
        self.rearm_every_s = rearm_every_s
        self.arm_grace_s = 1.0
        # a live set that went safe counts as lost for a flatness recompute only after this
        # long: a transient fault (a DAQ reading late on a busy host) is cleared by re-arming
        # within a tick or two, and recomputing the film for it would chase every hiccup
        self.dead_after_s = dead_after_s
        self._down_since: dict[int, float] = {}
        # a loop gap this long means the agents saw this supervisor as lost (their setpoint
        # watchdog: ``cli_run.stall_after_s`` takes it from the fleet's agents)
        self.stall_s = stall_s
        self.no_rearm: set[int] = set()  # safe because this supervisor was lost
        self._woke_ns = 0
        self.on_tick = on_tick
        self.log = log or (lambda s: None)
        self.set_ids = list(set_ids if set_ids is not None else range(plan.n_sets))
        missing = sorted(set(self.set_ids) - set(client.set_ids))
        if missing:
            raise ValueError(f"the client does not address sets {missing}")
        # live state (read by the display)
        self.plan_t_s = 0.0
        self.phase_index = -1
        self.setpoints_n = np.full(plan.n_sets, plan.initial_tension_n)
        self.down: dict[int, str] = {}
        self.holding = False
        self.status_line = ""
        self._armed_once: set[int] = set()
        self._last_arm_try: dict[int, float] = {}
        self._changes: list[Change] = []
        self._lock = threading.Lock()
        self._flat_cache: dict[tuple[int, tuple[int, ...]], np.ndarray] = {}
        self._flat_pending: tuple[int, tuple[int, ...]] | None = None
        self._flat_job: _Recompute | None = None
        self._flat_skipped: set[tuple[int, tuple[int, ...]]] = set()
        self._events: list[str] = []
        self.stats = {i: SetStats() for i in self.set_ids}
        self.tracking = TrackingRms()
        self._state_rx: collections.deque[tuple[int, bytes]] = collections.deque()
        client.view.add_state_listener(self._on_state)
        self.recomputes = 0
        # flatness-feedback phases: factory (runner, phase) -> object with targets() / close()
        self.feedback_factory = flatness_feedback
        self._feedback: Any = None
        self._feedback_index = -1
        client.add_change_listener(self._on_change)

    # ------------------------------------------------------------------ helpers

    def _on_change(self, ch: Change) -> None:
        with self._lock:
            self._changes.append(ch)

    def _note(self, kind: str, message: str, level: str = "info", **detail: object) -> None:
        self._events.append(message)
        self.log(message)
        self.client.event(kind, message, level=level, detail=dict(detail))

    def _publish(self, plan_t_s: float) -> None:
        pt = int(plan_t_s * 1e9)
        # one SetpointBatch per host when the client knows the fleet's hosts, else per set
        self.client.send_setpoints({sid: float(self.setpoints_n[sid]) for sid in self.set_ids}, pt)

    def _try_arm(self, sids: list[int], now: float) -> None:
        for sid in sids:
            last = self._last_arm_try.get(sid, -1e9)
            if now - last < self.rearm_every_s:
                continue
            self._last_arm_try[sid] = now
            self.client.command(sid, "arm")

    def _down_sets(self) -> dict[int, str]:
        """Sets that cannot follow the plan right now, with the reason."""
        out: dict[int, str] = {}
        view = self.client.view
        now = time.monotonic()
        for sid in self.set_ids:
            st = view.status(sid)
            if st.link != "live":
                out[sid] = st.lost_reason or "not live"
            elif st.state is not None and st.state.mode != "active" and self.arm:
                # just armed: its state may still show the old mode for a few ticks (a set
                # already down stays down while a re-arm is tried, or a stuck fault flickers)
                recent = now - self._last_arm_try.get(sid, -1e9) < self.arm_grace_s
                if sid in self._armed_once and (sid in self.down or not recent):
                    f = ",".join(st.state.faults)
                    out[sid] = f"mode {st.state.mode}" + (f" ({f})" if f else "")
                    if sid in self.no_rearm:
                        out[sid] += ", not re-armed: it went safe while this supervisor stalled"
        return out

    # ------------------------------------------------------------------ flatness

    def _lost_for_flatness(self, down: dict[int, str], now: float) -> tuple[int, ...]:
        """The down sets a flatness recompute must do without: lost links at once, live sets
        only once they have stayed down ``dead_after_s`` (a transient trip is re-armed)."""
        view = self.client.view
        return tuple(
            sorted(
                sid
                for sid in down
                if view.status(sid).link != "live"
                or now - self._down_since.get(sid, now) >= self.dead_after_s
            )
        )

    def _flatness_targets(self, index: int, dead: tuple[int, ...]) -> np.ndarray | None:
        """Targets of flatness phase ``index`` with ``dead`` sets, or None while computing."""
        ph = self.plan.phases[index]
        all_dead = tuple(sorted(set(dead) | set(ph.dead_sets())))
        key = (index, all_dead)
        if self._flat_job is not None and self._flat_job.key != key:
            self._cancel_recompute("the lost sets changed")
        if key in self._flat_cache:
            return self._flat_cache[key]
        if not dead:
            base = np.asarray(ph.params.get("tensions_n") or ph.hold_n, dtype=float)
            full = self.plan.held_at_start(index)
            full[list(ph.sets)] = base
            self._flat_cache[key] = full
            return full
        if self.solver is None:
            return None
        lost_here = sorted(set(all_dead) & set(ph.sets))
        if len(lost_here) > len(ph.sets) // 2:
            # more than half the film's sets lost: no plan makes up for that; hold
            if key not in self._flat_skipped:
                self._flat_skipped.add(key)
                self._note(
                    "recompute_skipped",
                    f"flatness phase {ph.name!r}: {len(lost_here)} of {len(ph.sets)} sets "
                    f"down ({lost_here}); holding the setpoints instead of recomputing",
                    "warning",
                    phase=ph.name,
                    dead_sets=list(all_dead),
                )
            return None
        if self._flat_job is None and self._flat_pending != key:
            self._flat_pending = key
            self._start_recompute(index, ph, all_dead, key)
        return None

    def _start_recompute(self, index, ph, all_dead, key) -> None:
        """Recompute in a worker process when the solver pickles (it must not hold the GIL
        the setpoint stream needs), else in a thread; :meth:`_poll_recompute` collects it."""
        args = (
            self.plan.n_sets,
            ph.disturbance,
            all_dead,
            self.plan.flatness_limits(ph),
            ph.params.get("mean_tension_n"),
        )
        job = _Recompute(self.solver, args, key, ph.name, index)
        job.start()
        self._flat_job = job

    def _cancel_recompute(self, why: str) -> None:
        """Drop a recompute nobody waits for any more (its phase ended, or the sets it plans
        around changed): its worker process would take a core for nothing. The process is
        stopped in a helper thread (terminate and join must not wait on the setpoint loop)."""
        job, self._flat_job = self._flat_job, None
        if job is None:
            return
        self._flat_pending = None
        threading.Thread(target=job.cancel, daemon=True, name="flatness-cancel").start()
        self._note(
            "recompute_cancelled",
            f"flatness recompute of phase {job.phase!r} without sets {list(job.args[2])} "
            f"cancelled: {why}",
            phase=job.phase,
            dead_sets=list(job.args[2]),
            pid=job.pid,
        )

    def _poll_recompute(self) -> None:
        job = self._flat_job
        if job is None or not job.done():
            return
        self._flat_job = None
        ph_name, all_dead = job.phase, job.args[2]
        try:
            t = job.result()
            lim = self.plan.flatness_limits(self.plan.phases[job.index])
            if t.shape != (self.plan.n_sets,) or not np.all(np.isfinite(t)):
                raise ValueError(f"solver returned {t!r}")
            t = np.clip(t, lim.tension_min_n, lim.tension_max_n)
            self._flat_cache[job.key] = t
            self.recomputes += 1
            self._note(
                "recompute",
                f"flatness phase {ph_name!r} recomputed without sets "
                f"{list(all_dead)} in {job.seconds:.2f} s",
                phase=ph_name,
                dead_sets=list(all_dead),
                seconds=round(job.seconds, 3),
                tensions_n=[round(float(x), 4) for x in t],
            )
        except Exception as e:  # keep holding; say why
            self._flat_cache[job.key] = self.setpoints_n.copy()
            self._note(
                "recompute_failed",
                f"flatness recompute failed: {e!r}"[:500],
                "error",
                phase=ph_name,
            )

    def _feedback_targets(self, index: int) -> np.ndarray:
        """Targets of a flatness-feedback phase: the live loop's setpoints (held until its
        model is ready, or when it failed)."""
        if self._feedback_index != index:
            self.close_feedback()
            self._feedback_index = index
            factory = self.feedback_factory
            if factory is None:
                from supervisor.flatness_live import for_phase as factory
            try:
                self._feedback = factory(self, self.plan.phases[index])
            except Exception as e:  # hold; say why
                self._note("flatness_failed", f"flatness feedback: {e!r}"[:500], "error")
        t = None if self._feedback is None else self._feedback.targets()
        if t is None:
            return self.setpoints_n.copy()
        lim = self.plan.flatness_limits(self.plan.phases[index])
        return np.clip(np.asarray(t, dtype=float), lim.tension_min_n, lim.tension_max_n)

    def close_feedback(self) -> None:
        if self._feedback is not None:
            try:
                self._feedback.close()
            finally:
                self._feedback = None

    def _targets(self, t_s: float, index: int, dead: tuple[int, ...]) -> np.ndarray:
        ph = self.plan.phases[index]
        if ph.kind == "flatness-feedback":
            return self._feedback_targets(index)
        if ph.kind == "flatness":
            tt = self._flatness_targets(index, dead)
            if tt is not None:
                return tt
            return self.setpoints_n.copy()  # hold while recomputing
        return self.plan.target_at(t_s)

    # ------------------------------------------------------------------ main loop

    def run(self, stop: threading.Event | None = None) -> RunResult:
        """Stream the plan to the end (or until aborted / ``stop``); returns the outcome."""
        stop = stop or threading.Event()
        plan = self.plan
        t_wall0 = time.monotonic()
        missing, refused = self._start(t_wall0)
        if refused is not None:
            return refused
        slew = SlewLimiter(plan.limits.slew_n_per_s, np.full(plan.n_sets, plan.initial_tension_n))
        self.setpoints_n = slew.value_n.copy()
        self._note(
            "plan_start",
            f"plan {plan.name!r} starts: {len(plan.phases)} phases, "
            f"{plan.duration_s:g} s, policy {self.policy}",
            plan=plan.name,
            duration_s=plan.duration_s,
            policy=self.policy,
            n_sets=plan.n_sets,
        )
        self._prime_and_arm(missing)
        tk = _Tick(next_tick=time.monotonic(), last_loop=time.monotonic())
        reason = "completed"
        code = EXIT_COMPLETED
        while tk.plan_t < plan.duration_s - 1e-9:
            if stop.is_set():
                reason, code = "stopped by the operator", EXIT_ABORTED
                break
            now = time.monotonic()
            self._check_stall(tk, now)
            down = self._update_down(now)
            if down and self.policy == "abort":
                reason, code = f"sets {sorted(down)} down (policy abort)", EXIT_ABORTED
                break
            if self.arm:
                self._rearm(now)
            self._poll_recompute()
            timed_out = self._advance(tk, slew, down, now)
            if timed_out is not None:
                reason, code = timed_out, EXIT_ABORTED
                break
            self._pace(tk, stop)
        self.plan_t_s = tk.plan_t
        return self._finish(
            code == EXIT_COMPLETED, code, reason, tk.plan_t, t_wall0, tk.late, tk.held_s
        )

    def _start(self, t_wall0: float) -> tuple[list[int], RunResult | None]:
        """Wait for the sets and resolve the flatness phases. Returns the sets not live and,
        when the run cannot start, its (aborted) result."""
        plan = self.plan
        self._prewarm_feedback()
        missing = self.client.view.wait_live(self.set_ids, self.start_timeout_s)
        if missing and self.policy == "abort":
            return missing, self._finish(
                False, EXIT_ABORTED, f"sets {missing} not live at start", 0.0, t_wall0, 0
            )
        if missing:
            self._note(
                "start_degraded",
                f"sets {missing} are not live at the start",
                "warning",
                sets=missing,
            )
        if plan.unresolved_flatness():
            if self.solver is None:
                return missing, self._finish(
                    False,
                    EXIT_ABORTED,
                    "the plan has flatness phases but no flatness solver is available",
                    0.0,
                    t_wall0,
                    0,
                )
            t0 = time.monotonic()
            plan.resolve_flatness(self.solver)
            self.log(f"flatness phases computed in {time.monotonic() - t0:.2f} s")
        return missing, None

    def _prewarm_feedback(self) -> None:
        """Load the flatness loop's model (unit and basis fields, disk cache) in a helper
        thread before the plan starts, so entering a ``flatness-feedback`` phase does not
        load it while the setpoint stream runs (only for the default loop). Not niced: a
        descheduled thread holding the GIL would stall the setpoint thread instead."""
        if self.feedback_factory is not None or not any(
            ph.kind == "flatness-feedback" for ph in self.plan.phases
        ):
            return

        def warm() -> None:
            try:
                from supervisor.flatness_live import default_model

                default_model()
            except Exception as e:  # the phase retries and reports it
                self.log(f"flatness feedback model not prebuilt: {e!r}"[:300])

        threading.Thread(target=warm, daemon=True, name="flatness-prewarm").start()

    def _prime_and_arm(self, missing: list[int]) -> None:
        """Prime every agent with a fresh setpoint, then arm the live ones."""
        for _ in range(3):
            self._publish(0.0)
            time.sleep(self.plan.period_s / 2)
        if not self.arm:
            return
        live = [s for s in self.set_ids if s not in missing]
        acks = self.client.command_wait(live, "arm", timeout_s=3.0)
        for sid, ev in acks.items():
            if ev is not None and ev.kind == "ack":
                self._armed_once.add(sid)
            else:
                why = ev.message if ev is not None else "no answer"
                self._note("arm_failed", f"set {sid} did not arm: {why}", "warning", set_id=sid)
            self._last_arm_try[sid] = time.monotonic()

    def _check_stall(self, tk: _Tick, now: float) -> None:
        """After a loop gap of ``stall_s`` the agents' supervisor watchdog fired: whatever is
        not active now stays disarmed until the operator arms it (a set seen active again
        leaves the list)."""
        gap, tk.last_loop = now - tk.last_loop, now
        if gap < self.stall_s or not self.arm:
            return
        self.no_rearm = set(self.set_ids)
        self._woke_ns = now_ns()
        self._note(
            "supervisor_stalled",
            f"supervisor stalled {gap:.1f} s: sets that went safe stay disarmed "
            "until armed again (sma-supervisor arm)",
            "warning",
            gap_s=round(gap, 3),
        )
        tk.next_tick = now

    def _update_down(self, now: float) -> dict[int, str]:
        """Who is down now: log the view's changes, note sets going down / coming back."""
        down = self._down_sets()
        with self._lock:
            changes, self._changes = self._changes, []
        for ch in changes:
            self._events.append(f"set {ch.set_id} {ch.kind}: {ch.reason}")
            self.log(f"set {ch.set_id} {ch.kind}: {ch.reason}")
        newly = sorted(set(down) - set(self.down))
        back = sorted(set(self.down) - set(down))
        if newly:
            self._note(
                "set_down",
                f"sets {newly} down: " + "; ".join(f"{s}: {down[s]}" for s in newly),
                "warning",
                sets=newly,
                policy=self.policy,
            )
        if back:
            self._note("set_back", f"sets {back} back in the plan", sets=back)
        self.down = down
        for sid in down:
            self._down_since.setdefault(sid, now)
        for sid in [s for s in self._down_since if s not in down]:
            del self._down_since[sid]
        return down

    def _rearm(self, now: float) -> None:
        """Re-arm live sets that dropped out of active (restarted agents, cleared faults)."""
        view = self.client.view
        rearm = []
        for sid in self.set_ids:
            st = view.status(sid)
            if (
                st.state is not None
                and st.state.mode == "active"
                and st.state.t_ns > self._woke_ns  # not the view's pre-stall state
            ):
                self.no_rearm.discard(sid)  # armed again (by the operator)
            if (
                st.link == "live"
                and st.state is not None
                and st.state.mode in ("inactive", "safe")
                and "estop" not in st.state.faults
                and sid not in self.no_rearm
            ):
                rearm.append(sid)
        if rearm:
            self._try_arm(rearm, now)
            for sid in rearm:
                self._armed_once.add(sid)

    def _advance(
        self, tk: _Tick, slew: SlewLimiter, down: dict[int, str], now: float
    ) -> str | None:
        """One tick of plan time: hold or step the setpoints, publish them, sample the sets.
        Returns the reason to abort when a hold lasted longer than ``hold_timeout_s``."""
        plan = self.plan
        dt = plan.period_s
        idx = plan.phase_index_at(tk.plan_t)
        ph = plan.phases[idx]
        dead = tuple(sorted(down))
        if ph.kind == "flatness":
            dead = self._lost_for_flatness(down, now)
        hold = bool(down) and self.policy == "hold" and ph.kind != "flatness"
        if hold:
            if tk.hold_since is None:
                tk.hold_since = now
                self._note(
                    "hold",
                    f"holding every setpoint at plan time {tk.plan_t:.1f} s "
                    f"while sets {list(dead)} are down",
                    "warning",
                    sets=list(dead),
                )
            if now - tk.hold_since > self.hold_timeout_s:
                why = "; ".join(f"{s}: {down[s]}" for s in dead)
                return f"sets {list(dead)} down for more than {self.hold_timeout_s:g} s ({why})"
            tk.held_s += dt
        else:
            if tk.hold_since is not None:
                self._note(
                    "resume",
                    f"resuming at plan time {tk.plan_t:.1f} s after holding "
                    f"{now - tk.hold_since:.1f} s",
                )
                tk.hold_since = None
            if idx != self.phase_index:
                self._enter_phase(idx)
            target = self._targets(tk.plan_t, idx, dead if ph.kind == "flatness" else ())
            self.setpoints_n = slew.step(target, dt)
        self.holding = hold
        self.plan_t_s = tk.plan_t
        self._publish(tk.plan_t)
        self._sample_stats(ph.name)
        if self.on_tick is not None:
            self.on_tick(self)
        if not hold:
            tk.plan_t += dt
        return None

    def _enter_phase(self, idx: int) -> None:
        """Mark the start of phase ``idx`` (the report segments by this event)."""
        ph = self.plan.phases[idx]
        self.phase_index = idx
        if ph.kind != "flatness-feedback":
            self.close_feedback()
        if self._flat_job is not None and self._flat_job.index != idx:
            self._cancel_recompute(f"phase {self._flat_job.phase!r} ended")
        t0_ns = now_ns()
        self._drain_states()
        self.tracking.start_phase(ph.name, t0_ns)
        self._note(
            "phase",
            f"phase {idx} {ph.name!r} ({ph.kind}) starts at plan time {ph.t0_s:g} s",
            name=ph.name,
            index=idx,
            t0_ns=t0_ns,
            phase_kind=ph.kind,
            plan_t0_s=ph.t0_s,
            duration_s=ph.duration_s,
            sets=list(ph.sets),
        )

    def _pace(self, tk: _Tick, stop: threading.Event) -> None:
        """Sleep to the next tick; far behind (machine stalled): realign, do not burst."""
        dt = self.plan.period_s
        tk.next_tick += dt
        sleep = tk.next_tick - time.monotonic()
        if sleep > 0:
            stop.wait(sleep)
        else:
            tk.late += 1
            if sleep < -5 * dt:
                tk.next_tick = time.monotonic()

    def _on_state(self, sid: int, raw: bytes) -> None:
        """zenoh thread: keep the raw State for :meth:`_drain_states` (only once the plan
        runs: earlier samples are not counted, and a backlog would stall the first tick)."""
        if self.tracking.starts_ns and self.tracking.end_ns is None:
            self._state_rx.append((sid, raw))

    def _drain_states(self) -> None:
        """Count every State received since the last call in :attr:`tracking` (a light
        parse of the four fields it needs: ~200 States per tick in the demo)."""
        rows: dict[int, list[tuple[int, float, bool]]] = {}
        q = self._state_rx
        loads = json.loads
        while q:
            sid, raw = q.popleft()
            try:
                d = loads(raw)
                t, y, sp, mode = d["t_ns"], d["tension_n"], d["setpoint_n"], d["mode"]
            except (ValueError, KeyError, TypeError):
                continue
            if type(t) is not int or not isinstance(y, (int, float)):
                continue
            if not isinstance(sp, (int, float)):
                continue
            rows.setdefault(sid, []).append((t, float(y) - float(sp), mode == "active"))
        for sid, r in rows.items():
            t, e, a = zip(*r, strict=True)
            self.tracking.add(sid, np.array(t, np.int64), np.array(e), np.array(a, bool))

    def _sample_stats(self, phase: str) -> None:
        """Count the States received since the last tick (``phase`` is found by t_ns)."""
        self._drain_states()

    def _stats_from_tracking(self) -> None:
        """:attr:`stats` (the end-of-run table) from :attr:`tracking`: the report's RMS."""
        tr = self.tracking
        for sid in self.set_ids:
            st = tr.sets.get(sid)
            if st is None:
                continue
            per: dict[str, list[float]] = {}
            for i, n in st.n.items():
                acc = per.setdefault(tr.names[i], [0, 0.0])
                acc[0] += n
                acc[1] += st.sum_sq_n2[i]
            self.stats[sid] = SetStats(
                n=st.samples,
                sum_sq_n2=sum(st.sum_sq_n2.values()),
                max_abs_n=st.max_abs_n,
                per_phase=per,
            )

    def _finish(
        self,
        completed: bool,
        code: int,
        reason: str,
        plan_t: float,
        t_wall0: float,
        late: int,
        held_s: float = 0.0,
    ) -> RunResult:
        self.close_feedback()
        self._cancel_recompute("the run ended")
        t_end_ns = now_ns()
        self.tracking.end(t_end_ns)
        time.sleep(0.25)  # States sampled before the end still in flight count too
        self._drain_states()
        self._stats_from_tracking()
        down = sorted(self._down_sets()) if completed else sorted(self.down)
        if completed and down:
            code = EXIT_DEGRADED
            reason = f"completed, but sets {down} were down at the end"
        if self.disarm_at_end or code == EXIT_ABORTED:
            acks = self.client.command_wait(self.set_ids, "disarm", timeout_s=2.0)
            n_ack = sum(1 for e in acks.values() if e is not None)
            self.log(f"disarmed {n_ack}/{len(self.set_ids)} sets")
        self._note(
            "plan_end",
            f"plan {self.plan.name!r} ended: {reason}",
            "info" if code == EXIT_COMPLETED else "warning",
            plan=self.plan.name,
            exit_code=code,
            plan_t_s=round(plan_t, 3),
            completed=completed,
            t_end_ns=t_end_ns,
        )
        return RunResult(
            completed=completed and code != EXIT_ABORTED,
            exit_code=code,
            reason=reason,
            plan_t_s=plan_t,
            wall_s=time.monotonic() - t_wall0,
            down_at_end=down,
            stats=self.stats,
            events=self._events,
            held_s=held_s,
            recomputes=self.recomputes,
            tracking=self.tracking,
            late_ticks=late,
        )


def _recompute_worker(conn, solver, args) -> None:
    """Worker process: run the flatness solver once and send the answer back. It runs
    niced and without numpy's huge pages (sim.background): on a shared host the agents'
    loops and the DAQ come before a plan computation."""
    from sim.background import background_numerics

    background_numerics(RECOMPUTE_NICE)
    try:
        conn.send(("ok", np.asarray(solver(*args), dtype=float)))
    except Exception as e:
        conn.send(("error", repr(e)[:500]))
    finally:
        conn.close()


class _Recompute:
    """One flatness recompute, in a spawned process (picklable solver) or a thread."""

    def __init__(self, solver, args, key, phase: str, index: int) -> None:
        self.solver, self.args, self.key, self.phase, self.index = solver, args, key, phase, index
        self.seconds = 0.0
        self._t0 = 0.0
        self._proc = None
        self._conn = None
        self._thread: threading.Thread | None = None
        self._out: tuple[str, object] | None = None
        self._lock = threading.Lock()
        self._cancelled = False

    def start(self) -> None:
        """Launch in a helper thread: pickling the solver (membrane factorisations) and
        spawning a process take long enough, on the setpoint loop, to trip every agent's
        setpoint watchdog (seen in the full demo; see bench/NOTES.md)."""
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._launch, daemon=True, name="flatness")
        self._thread.start()

    def _launch(self) -> None:
        import pickle

        lookup = getattr(self.solver, "cached", None)
        if callable(lookup):
            try:
                hit = lookup(*self.args)
            except Exception:  # a broken cache is just a miss
                hit = None
            if hit is not None:
                self._out = ("ok", np.asarray(hit, dtype=float))
                return
        try:
            pickle.dumps(self.solver)
            picklable = True
        except Exception:
            picklable = False
        if not picklable:
            try:
                self._out = ("ok", np.asarray(self.solver(*self.args), dtype=float))
            except Exception as e:
                self._out = ("error", repr(e)[:500])
            return
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=False)
        with self._lock:
            if self._cancelled:
                return
            self._proc = ctx.Process(
                target=_recompute_worker,
                args=(child, self.solver, self.args),
                daemon=True,
                name="flatness-recompute",
            )
            self._proc.start()
        child.close()
        try:
            out = parent.recv()
        except (EOFError, OSError):
            self._proc.join(timeout=5.0)
            out = ("error", f"the recompute process exited ({self._proc.exitcode})")
        finally:
            parent.close()
        self._out = out
        self._proc.join(timeout=10.0)

    def done(self) -> bool:
        # never joins here: a spawned process can take a second to exit after answering, and
        # done() runs on the setpoint loop (the helper thread reaps the process)
        if self._out is not None and not self.seconds:
            self.seconds = time.monotonic() - self._t0
        return self._out is not None

    def result(self) -> np.ndarray:
        assert self._out is not None
        kind, val = self._out
        if kind != "ok":
            raise RuntimeError(str(val))
        return val  # type: ignore[return-value]

    @property
    def pid(self) -> int | None:
        """The worker process's pid once spawned (None in a thread or before)."""
        p = self._proc
        return None if p is None else p.pid

    def cancel(self) -> None:
        """Stop a running worker process (a thread just finishes in the background)."""
        with self._lock:
            self._cancelled = True
        if self._proc is not None and self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=2.0)
