"""The agent's lifecycle: explicit modes, an allowed-transitions table, retryable vs fatal faults.

Modes (the wire's ``MODES``)::

    unconfigured --configure--> inactive --arm--> active --disarm--> inactive
                                inactive --identify--> identifying --identify_done--> inactive
    any --estop--> safe (latched: only ``reset`` leaves it)
    any --fault(retryable)--> safe (not latched: ``arm`` may re-enter active once it clears)
    any --fault(fatal)--> fault --reset--> unconfigured (the channel is re-opened)

Only ``active`` and ``identifying`` may put a voltage on the output; every other mode holds
0 V. Every request returns a :class:`Transition` (accepted or not), which the node publishes
as an event, so nothing changes mode silently.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Mode(enum.StrEnum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    IDENTIFYING = "identifying"
    SAFE = "safe"
    FAULT = "fault"


U, IN, A, ID, S, F = (
    Mode.UNCONFIGURED,
    Mode.INACTIVE,
    Mode.ACTIVE,
    Mode.IDENTIFYING,
    Mode.SAFE,
    Mode.FAULT,
)

TRIGGERS = ("configure", "arm", "disarm", "identify", "identify_done", "estop", "fault", "reset")

# (mode, trigger) -> next mode. "fault" is resolved to safe or fault by the failure's kind.
ALLOWED: dict[tuple[Mode, str], Mode] = {
    (U, "configure"): IN,
    (U, "estop"): U,
    (IN, "configure"): IN,
    (IN, "arm"): A,
    (IN, "identify"): ID,
    (IN, "disarm"): IN,
    (IN, "reset"): IN,
    (IN, "estop"): S,
    (A, "disarm"): IN,
    (A, "arm"): A,
    (A, "estop"): S,
    (ID, "identify_done"): IN,
    (ID, "disarm"): IN,
    (ID, "estop"): S,
    (S, "arm"): A,  # guarded: only when the safe state is not latched by an estop
    (S, "disarm"): S,
    (S, "reset"): IN,
    (S, "configure"): S,
    (S, "estop"): S,
    (F, "reset"): U,
    (F, "estop"): F,
}

ENERGISED = frozenset({A, ID})


@dataclass(frozen=True, slots=True)
class Failure:
    """Why the agent left closed loop. Retryable: the cause can clear (stale input, lost
    supervisor, a bad sample). Fatal: retrying cannot help (channel gone, wire overheated)."""

    code: str
    message: str
    retryable: bool = True


@dataclass(frozen=True, slots=True)
class Transition:
    """The outcome of one lifecycle request; ``accepted`` False leaves the mode unchanged."""

    t_ns: int
    trigger: str
    from_mode: Mode
    to_mode: Mode
    accepted: bool
    reason: str = ""
    failure: Failure | None = None

    @property
    def changed(self) -> bool:
        return self.accepted and self.from_mode != self.to_mode


class Lifecycle:
    """The mode of one agent; not thread safe (the control loop thread owns it)."""

    def __init__(self) -> None:
        self.mode = Mode.UNCONFIGURED
        self.latched = False  # an estop holds safe until reset
        self.last_failure: Failure | None = None

    @property
    def energised(self) -> bool:
        """True when the output may carry a non-zero voltage."""
        return self.mode in ENERGISED

    def can(self, trigger: str) -> bool:
        if trigger == "fault":
            return True
        if (self.mode, trigger) not in ALLOWED:
            return False
        return not (self.mode is S and trigger == "arm" and self.latched)

    def request(
        self, trigger: str, t_ns: int, reason: str = "", failure: Failure | None = None
    ) -> Transition:
        """Try a transition; returns what happened (never raises for a refused transition)."""
        frm = self.mode
        if trigger not in TRIGGERS:
            return Transition(t_ns, trigger, frm, frm, False, f"unknown trigger {trigger!r}")
        if trigger == "fault":
            if failure is None:
                failure = Failure("unspecified", reason or "fault", retryable=False)
            if frm is F:
                to = F
            else:
                to = S if failure.retryable else F
            self.mode = to
            self.last_failure = failure
            return Transition(t_ns, trigger, frm, to, True, reason or failure.message, failure)
        if not self.can(trigger):
            why = (
                "safe state latched by estop: reset first"
                if (frm is S and trigger == "arm")
                else f"{trigger} is not allowed in mode {frm.value}"
            )
            return Transition(t_ns, trigger, frm, frm, False, why)
        to = ALLOWED[(frm, trigger)]
        if trigger == "estop" and to is S:
            self.latched = True
        elif to is not S:
            self.latched = False
        if trigger == "reset":
            self.last_failure = None
        self.mode = to
        return Transition(t_ns, trigger, frm, to, True, reason)
