"""The supervisor: lifecycle states and their transition table, every trip, latched
faults, the per-command limits and the safe output. Nothing else assigns a state.

Lifecycle (ros2_control's states, without its dead end), the table TRANSITIONS::

    unconfigured --start--> inactive (I/O up, valve null) --activate--> active
    active --deactivate--> inactive (valve null: the last command is NOT left applied)
    unconfigured/inactive/active --fault--> fault (latched, safe output) --reset--> inactive
    any --stop--> shutdown

Each transition calls the rig's lifecycle hook of that event (Rig.on_activate,
on_deactivate, on_reset, on_fault; no-ops unless a backend has a device state machine to
walk, as a CANopen valve has).

A fault latches, as on a CiA 408 valve or a LinuxCNC/Mesa watchdog: it drives the output
to the configured safe state and only an explicit `reset` clears it (activating from
fault is refused). Every fault has a code (FAULT_CODES), a message and the period it
happened in.

Trips are two tables, each entry (fault code, test, message): MEASUREMENT trips run on
every sample (non-finite, rig status bits, stale/missing, out of range), ACTIVE trips
only while active (host heartbeat, measured velocity). The service adds the trips it
sees itself (rig.read/rig.write raised, controller non-finite or diverged (`diverged`),
overruns, internal) through `trip`. A new check is one method and one entry in its table.

Fault reactions (CiA 408 FAULT_DISABLED / FAULT_HOLD):
- ``null``: `rig.safe_output()` at once, then the valve command 0 with enable off;
- ``hold``: closed-loop hold of the last good position with a simple PD hold law
  u = hold_kp (x_hold - x1) - hold_kd x2 (not the active controller: it may be the very
  thing that failed). Faults whose measurement or rig I/O is untrustworthy (rig_read,
  rig_write, stale, nonfinite_measurement, out_of_range, rig_status, internal) degrade a
  hold to null, and so does any later bad measurement while holding.

Freshness has one owner, this module: a backend only flags each sample fresh or not
(Measurement.fresh, seq) and reports its device conditions; the supervisor counts the
stale run, decides when the sensors have settled (SETTLED_PERIODS fresh in a row, or the
axis activated) and which limit applies (the start-up grace before, max_stale_periods
after).

Loop timing: an overrun run (max_consecutive_overruns late periods in a row) is the fault
`overruns` only while ACTIVE, where a late command moves the axis. While INACTIVE (valve
null) it is counted and shown in health, never latched: an idle service on a loaded
machine needs no reset. Activation is refused (`not_keeping_time`) while the loop is not
keeping time, as TimeKeeping defines from the recent periods.

Host heartbeat: when a watchdog is armed (config or `set_host_watchdog`) and no heartbeat
arrives for `timeout` seconds of loop time while ACTIVE, the fault `host_heartbeat`
latches with `heartbeat_reaction` (default hold): the axis holds position and stays held
until a `reset`; a late heartbeat does not resume motion by itself.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ehss_rt.errors import CodedError, ServiceError
from ehss_rt.plausibility import MotionPlausibility

if TYPE_CHECKING:
    from ehss_rt.controllers.base import Controller
    from ehss_rt.model import HydraulicParams
    from ehss_rt.rig import Measurement, Rig

# Lifecycle states: the telemetry's `state` column indexes STATE_NAMES.
STATE_NAMES: tuple[str, ...] = ("unconfigured", "inactive", "active", "fault", "shutdown")
UNCONFIGURED, INACTIVE, ACTIVE, FAULT, SHUTDOWN = range(5)

# Fault codes; index 0 means "no fault" (the telemetry's `fault` column indexes these).
FAULT_CODES: tuple[str, ...] = (
    "none",
    "rig_read",  # rig.read() raised
    "rig_write",  # rig.write() raised
    "stale",  # no fresh measurement for more than max_stale_periods
    "nonfinite_measurement",  # NaN/inf in position or pressures
    "out_of_range",  # position or pressure outside the configured range
    "controller_nonfinite",  # controller set `nonfinite` or returned NaN/inf
    "overruns",  # max_consecutive_overruns periods in a row missed their deadline
    "host_heartbeat",  # armed host watchdog expired while active
    "rig_status",  # backend reported status bits
    "velocity",  # measured |dx/dt| beyond velocity_trip
    "internal",  # an exception in the service's own per-period code
    "frozen_sensor",  # measured motion disagrees with valve flow and pressures
    "controller_diverged",  # the law's adaptive weights non-finite or beyond weight_max
)
FAULT_INDEX: dict[str, int] = {c: i for i, c in enumerate(FAULT_CODES)}

F_RIG_READ = FAULT_INDEX["rig_read"]
F_RIG_WRITE = FAULT_INDEX["rig_write"]
F_STALE = FAULT_INDEX["stale"]
F_NONFINITE = FAULT_INDEX["nonfinite_measurement"]
F_RANGE = FAULT_INDEX["out_of_range"]
F_CONTROLLER = FAULT_INDEX["controller_nonfinite"]
F_OVERRUNS = FAULT_INDEX["overruns"]
F_HEARTBEAT = FAULT_INDEX["host_heartbeat"]
F_STATUS = FAULT_INDEX["rig_status"]
F_VELOCITY = FAULT_INDEX["velocity"]
F_INTERNAL = FAULT_INDEX["internal"]
F_FROZEN = FAULT_INDEX["frozen_sensor"]
F_DIVERGED = FAULT_INDEX["controller_diverged"]
FROZEN_MIN_PERIODS = 5  # the shortest frozen-sensor window that is checked
FAULT_LOG_LEN = 64  # latched-fault records kept for the black box
SETTLED_PERIODS = 10  # fresh samples in a row that end the start-up grace

# faults after which the measurement or the rig cannot be trusted to close a hold loop
_NULL_ONLY = frozenset(
    (F_RIG_READ, F_RIG_WRITE, F_STALE, F_NONFINITE, F_RANGE, F_STATUS, F_INTERNAL, F_FROZEN)
)

Event = Literal["start", "activate", "deactivate", "fault", "reset", "stop"]

# (state, event) -> next state; a pair not in the table is refused (TransitionError)
TRANSITIONS: dict[tuple[int, str], int] = {
    (UNCONFIGURED, "start"): INACTIVE,
    (INACTIVE, "activate"): ACTIVE,
    (ACTIVE, "deactivate"): INACTIVE,
    (UNCONFIGURED, "fault"): FAULT,
    (INACTIVE, "fault"): FAULT,
    (ACTIVE, "fault"): FAULT,
    (FAULT, "reset"): INACTIVE,
    **{(s, "stop"): SHUTDOWN for s in (UNCONFIGURED, INACTIVE, ACTIVE, FAULT, SHUTDOWN)},
}


class TransitionError(CodedError):
    """An event the transition table does not allow in the current state."""

    def __init__(self, state: int, event: str) -> None:
        super().__init__("bad_transition", f"{event} is not allowed in state {STATE_NAMES[state]}")


class SupervisorConfig(BaseModel):
    """``[supervisor]``: limits, watchdogs and the fault reaction."""

    model_config = ConfigDict(extra="forbid")

    # working range: trajectories must stay inside; a measured x beyond it by more than
    # stroke_margin is an out_of_range fault (the plant's end stops are at +-0.15 m)
    stroke_min: float = Field(-0.1, ge=-10.0, le=10.0, description="lower stroke limit [m]")
    stroke_max: float = Field(0.1, ge=-10.0, le=10.0, description="upper stroke limit [m]")
    stroke_margin: float = Field(
        0.01, ge=0.0, le=1.0, description="measured x may exceed the stroke by this [m]"
    )
    velocity_max: float = Field(
        0.08, gt=0.0, le=10.0, description="largest trajectory velocity accepted [m/s]"
    )
    accel_max: float = Field(
        10.0, gt=0.0, le=1000.0, description="largest trajectory acceleration [m/s^2]"
    )
    velocity_trip: float = Field(
        0.3,
        gt=0.0,
        le=100.0,
        description="measured |dx/dt| (rig timestamps) beyond this while active: fault [m/s]",
    )
    pressure_min: float = Field(-1e6, ge=-1e8, le=1e9, description="lowest valid p1, p2 [Pa]")
    pressure_max: float = Field(23e6, gt=0.0, le=1e9, description="highest valid p1, p2 [Pa]")
    u_max: float = Field(10.0, gt=0.0, le=10.0, description="|u| limit on every command [V]")
    slew_v_per_s: float = Field(
        20000.0, gt=0.0, le=1e7, description="command slew limit [V/s] (20 V/ms: full range)"
    )
    max_stale_periods: int = Field(
        3, ge=0, le=10000, description="stale/missing samples in a row tolerated"
    )
    startup_grace_s: float = Field(
        2.0, ge=0.0, le=60.0,
        description="after start, stale runs up to this long are tolerated until the "
        "sensors have been fresh for 10 periods in a row or the axis is activated (a bus, a "
        "device or an emulator still coming up, a cold process's first periods; the valve "
        "is null meanwhile); then max_stale_periods applies",
    )
    timing_window_s: float = Field(
        1.0, gt=0.0, le=60.0,
        description="activation is refused while the loop is not keeping time over the last "
        "timing_window_s (at least 2 x max_consecutive_overruns periods): a run of "
        "max_consecutive_overruns overruns in it, or more than half of its periods overran "
        "(ehss_rt.supervisor.TimeKeeping)",
    )
    host_heartbeat_timeout_s: float = Field(
        0.0, ge=0.0, le=3600.0, description="host watchdog armed at start; 0 = off"
    )
    capacity_warn_s: float = Field(
        0.2, ge=0.0, le=60.0,
        description="trajectory_exceeds_capacity warning (ehss_rt.capacity): the command "
        "saturated in 90 % of a window this long with |e| growing; 0 = off",
    )  # fmt: skip
    fault_reaction: Literal["null", "hold"] = Field("null", description="safe output on fault")
    heartbeat_reaction: Literal["null", "hold"] = Field(
        "hold", description="reaction to a lost host heartbeat"
    )
    bumpless_tau_s: float = Field(
        0.05,
        ge=0.0,
        le=10.0,
        description="controller switch: the old law keeps running and the command fades "
        "from its output to the new law's with this time constant (bumpless even while "
        "the new law's filters settle); 0 = switch at once",
    )
    start_tolerance_m: float = Field(
        0.5e-3,
        ge=0.0,
        le=1.0,
        description="start / load_trajectory (while active): the trajectory's x1d(0) may be "
        "this far from the measured position [m]; farther is refused (trajectory_start) "
        "unless the request asks for an approach move",
    )
    hold_kp: float = Field(2000.0, ge=0.0, le=1e6, description="hold law gain [V/m]")
    hold_kd: float = Field(0.0, ge=0.0, le=1e4, description="hold law damping [V s/m]")
    # frozen position sensor (ehss_rt.plausibility): measured vs flow-implied motion
    frozen_window_s: float = Field(
        0.03, ge=0.0, le=1.0, description="sliding window of the frozen-sensor check [s]; 0 = off"
    )
    frozen_min_motion_m: float = Field(
        0.15e-3, gt=0.0, le=0.1,
        description="check only when the valve flow implies more motion than this per window [m]",
    )
    frozen_spool_tau_s: float = Field(
        0.003, ge=0.0, le=0.1, description="valve spool time constant in the flow prediction [s]"
    )
    frozen_model_factor: float = Field(
        3.0, ge=1.0, le=100.0,
        description="beta_e and Ctl may be off by this factor either way: the check uses the "
        "smallest motion any of them implies",
    )
    frozen_ratio: float = Field(
        0.2, gt=0.0, lt=1.0,
        description="frozen_sensor when the measured motion is below this share of the implied",
    )

    # controller divergence: the RBF laws' weights are normalised (proposed.py: W_i scales
    # the largest x_i' the nominal model can produce), so |W| >> 1 is no estimate at all;
    # on the paper's references in both scenarios the peak is 0.95 (README "Reliability")
    weight_max: float = Field(
        10.0, ge=0.0, le=1e9,
        description="controller_diverged when an adaptive weight |W_hat| exceeds this or is "
        "non-finite, while active; 0 = off",
    )

    @model_validator(mode="after")
    def _ordered(self) -> SupervisorConfig:
        if not self.stroke_min < self.stroke_max:
            raise ValueError(
                f"stroke_min ({self.stroke_min}) must be below stroke_max ({self.stroke_max})"
            )
        if not self.pressure_min < self.pressure_max:
            raise ValueError(
                f"pressure_min ({self.pressure_min}) must be below pressure_max "
                f"({self.pressure_max})"
            )
        return self


class TimeKeeping:
    """Is the loop keeping time? Judged from the recent periods, for the activation gate.

    The loop keeps time when, over the last `window` periods (timing_window_s, at least
    2 x max_run), (1) no run of `max_run` (max_consecutive_overruns) overruns in a row
    reached its end or is still going, the run that would fault an active axis, and
    (2) at most half of them overran (a loop late every other period never makes such a
    run, yet does not keep its rate). Overruns are also counted by state: those while
    not ACTIVE (valve null) are shown in health and never latch.

    Fed once per period by the service (`observe`, from the loop's counters) and at each
    run of `max_run` (`run`); loop thread only, plain attributes for readers."""

    __slots__ = (
        "_last",
        "_oldest",
        "_ring",
        "idle_overruns",
        "idle_runs",
        "k",
        "last_run_k",
        "max_run",
        "period",
        "run_now",
        "window",
    )

    def __init__(self, period: float, max_run: int, window_s: float) -> None:
        self.period = period
        self.max_run = max_run
        # at least 2 runs long (a run must fit in it), at most 100,000 periods (the ring)
        self.window = min(max(2 * max_run, round(window_s / period)), 100_000)
        self._ring = [0] * self.window  # the loop's overrun total at each recent period
        self._last = 0  # the total at the last observe
        self._oldest = 0
        self.k = 0
        self.run_now = 0  # overruns in a row up to the last period
        self.last_run_k = -(1 << 62)  # period of the last run of max_run (none yet)
        self.idle_overruns = 0  # overruns while not ACTIVE: counted, never latched
        self.idle_runs = 0  # runs of max_run while not ACTIVE (an active axis faults)

    def _count(self, total: int, in_a_row: int, active: bool) -> None:
        if total != self._last:
            if not active:
                self.idle_overruns += total - self._last
            self._last = total
        self.run_now = in_a_row

    def observe(self, k: int, total: int, in_a_row: int, active: bool) -> None:
        """Period k starts; `total`/`in_a_row`: the loop's overrun counters so far."""
        self._count(total, in_a_row, active)
        i = k % self.window
        self._oldest = self._ring[i]  # the total `window` periods ago
        self._ring[i] = total
        self.k = k
        if in_a_row >= self.max_run:
            self.last_run_k = k - 1  # the run's latest late period

    def run(self, k: int, total: int, in_a_row: int, active: bool) -> None:
        """A run reached max_run overruns in a row at period k (`total`/`in_a_row`: the
        loop's counters then). Its overruns are counted here as well as at the next
        period's observe, so that a health read in between (another thread) sees the
        run with its overruns and "now"."""
        self._count(total, in_a_row, active)
        self.last_run_k = max(self.last_run_k, k)
        if not active:
            self.idle_runs += 1  # after the overruns: a reader that sees it sees them

    def in_window(self) -> int:
        """Overruns over the last `window` periods (fewer periods early on)."""
        return self._last - (self._oldest if self.k >= self.window else 0)

    def refusal(self) -> str:
        """'' while the loop keeps time, else why not (the activation's refusal)."""
        w, ms = self.window, self.period * 1e3
        on_time = self.k - 1 - self.last_run_k  # periods since the last run's last one
        if self.run_now >= self.max_run or on_time < w:
            ago = "now" if self.run_now >= self.max_run else f"{on_time} periods ago"
            why = f"{self.max_run} overruns in a row (max_consecutive_overruns), {ago}"
        elif 2 * self.in_window() > w:
            why = f"{self.in_window()} of the last {w} periods overran"
        else:
            return ""
        return (f"the loop is not keeping time: {why}; activation needs {w} periods "
                f"({w * ms / 1e3:g} s at {ms:g} ms) with no run of {self.max_run} overruns "
                f"and at most half of them late (health: timing)")

    def summary(self) -> dict:
        runs = self.idle_runs  # read before the overruns (written after them, in run)
        why = self.refusal()
        return {
            "keeping_time": not why,
            "why_not": why or None,
            "window_periods": self.window,
            "overruns_in_window": self.in_window(),
            "overruns_in_a_row": self.run_now,
            "overruns_while_idle": self.idle_overruns,
            "overrun_runs_while_idle": runs,
        }


# a trip: (fault code, test that is True when it trips, message built only then)
MeasurementTrip = tuple[int, Callable[["Measurement"], bool], Callable[["Measurement"], str]]
ActiveTrip = tuple[int, Callable[[float, float], bool], Callable[[float, float], str]]


class Supervisor:
    """State, latched fault, trips and per-command limits. Loop thread only, except the
    plain attributes other threads may read for status. `rig` (None offline) gets the
    lifecycle hooks and the safe output."""

    def __init__(
        self,
        cfg: SupervisorConfig,
        period: float,
        rig: Rig | None = None,
        nominal: HydraulicParams | None = None,
        max_consecutive_overruns: int = 10,
    ) -> None:
        self.cfg = cfg
        self.period = period
        self.rig = rig
        self.state = UNCONFIGURED
        self.fault_code = 0
        self.fault_message = ""
        self.fault_period = -1
        self.fault_t = 0.0
        self.faults = 0  # latched faults so far
        self.fault_counts = [0] * len(FAULT_CODES)
        self.suppressed = 0  # fault conditions seen while already latched
        # the latched faults' records with their count, newest last, kept past a reset: the
        # black box reads every one it has not seen, however fast they came
        self.fault_log: deque[tuple[int, dict]] = deque(maxlen=FAULT_LOG_LEN)
        self.rig_errors = 0  # rig I/O errors once a fault has latched (safe output kept on)
        self.holding = False  # latched fault with reaction hold still holding
        self.x_hold = 0.0
        # The values below are written only by this class's methods (others read them;
        # tests/unit/test_single_writer.py checks it).
        self.u_last = 0.0  # last command written (for slew and bumpless switches)
        self.slew_step = cfg.slew_v_per_s * period
        self.u_max = cfg.u_max
        self.stale = 0
        self.last_seq = -1
        # start-up grace (startup_grace_s): until the sensors have been fresh for
        # SETTLED_PERIODS in a row (a cold process's first periods are late and miss
        # frames) or the axis is activated, stale runs up to grace_periods are tolerated
        self.settled = False
        self._fresh_run = 0
        self.grace_periods = max(cfg.max_stale_periods, round(cfg.startup_grace_s / period))
        self.timing = TimeKeeping(period, max_consecutive_overruns, cfg.timing_window_s)
        self.x_lo = cfg.stroke_min - cfg.stroke_margin
        self.x_hi = cfg.stroke_max + cfg.stroke_margin
        self.p_lo, self.p_hi = cfg.pressure_min, cfg.pressure_max
        # host watchdog, in loop time
        self.hb_timeout = cfg.host_heartbeat_timeout_s
        self.hb_last = 0.0
        self.MEASUREMENT: list[MeasurementTrip] = [
            (F_NONFINITE, self._nonfinite, self._nonfinite_msg),
            (F_STATUS, self._status_bits, self._status_msg),
            (F_STALE, self._stale, self._stale_msg),
            (F_RANGE, self._out_of_range, self._range_msg),
        ]
        # frozen-sensor check: needs the nominal model (the service passes it)
        self.motion: MotionPlausibility | None = None
        # A window of fewer than FROZEN_MIN_PERIODS periods cannot tell a frozen sensor
        # from quantisation and one late sample (at 20 Hz, 30 ms is one period: the vcan
        # suite false-tripped): the check is then off, and health says why.
        n = round(cfg.frozen_window_s / period)
        if nominal is None or n == 0:
            self.motion_check = "off (frozen_window_s = 0)" if n == 0 else "off (no model)"
        elif n < FROZEN_MIN_PERIODS:
            self.motion_check = (
                f"off: frozen_window_s {cfg.frozen_window_s:g} s is {n} period(s) at this rate, "
                f"the check needs >= {FROZEN_MIN_PERIODS}"
            )
        else:
            self.motion = MotionPlausibility(
                nominal, period, n, cfg.frozen_min_motion_m, cfg.frozen_ratio,
                cfg.frozen_spool_tau_s, cfg.frozen_model_factor,
            )
            self.motion_check = f"on ({n} periods)"
        self.ACTIVE: list[ActiveTrip] = [
            (F_HEARTBEAT, self._heartbeat_lost, self._heartbeat_msg),
            (F_VELOCITY, self._too_fast, self._velocity_msg),
        ]

    # --- lifecycle ---------------------------------------------------------------------
    def transition(self, event: Event) -> int:
        """Take `event` through TRANSITIONS (TransitionError if not allowed there), call
        the rig's hook of that event first, and return the new state."""
        new = TRANSITIONS.get((self.state, event))
        if new is None:
            raise TransitionError(self.state, event)
        if event == "activate" and (why := self.timing.refusal()):
            raise ServiceError("not_keeping_time", why)  # before the rig's hook: no change
        rig = self.rig
        if rig is not None:
            if event == "activate":
                rig.on_activate()
            elif event == "deactivate":
                rig.on_deactivate()
            elif event == "reset":
                rig.on_reset()
        if event == "activate":
            self.settled = True  # an active axis gets max_stale_periods, never the grace
            self.u_last = 0.0  # bumpless: the law starts from the valve at null
        if event == "reset":
            self.fault_code = 0
            self.fault_message = ""
            self.fault_period = -1
            self.holding = False
            self.stale = 0
        self.state = new
        if event == "deactivate":
            self.u_last = 0.0
            self.safe_output()  # valve null now, never the last command
        return new

    def safe_output(self) -> None:
        """The rig's safe output; an error there is counted, never raised (the loop
        keeps applying the safe state every period)."""
        if self.rig is None:
            return
        try:
            self.rig.safe_output()
        except Exception:
            self.rig_error()

    # --- faults ------------------------------------------------------------------------
    def trip(self, code: int, message: str, k: int, t: float, x_good: float) -> bool:
        """Latch a fault (first one wins) and apply its reaction. Returns True if it is
        new. `x_good`: last good position, the hold target."""
        if self.state == FAULT or self.state == SHUTDOWN:
            self.suppressed += 1
            return False
        self.state = TRANSITIONS[(self.state, "fault")]
        self.fault_code = code
        self.fault_message = message
        self.fault_period = k
        self.fault_t = t
        self.faults += 1
        self.fault_counts[code] += 1
        reaction = self.cfg.heartbeat_reaction if code == F_HEARTBEAT else self.cfg.fault_reaction
        self.holding = reaction == "hold" and code not in _NULL_ONLY
        self.x_hold = x_good
        self.fault_log.append((self.faults, self.fault_dict() or {}))
        if self.rig is not None:
            try:
                self.rig.on_fault()
            except Exception:
                self.rig_errors += 1
        if not self.holding:
            self.safe_output()
        return True

    def fault_dict(self) -> dict | None:
        if self.state != FAULT:
            return None
        return {
            "code": FAULT_CODES[self.fault_code],
            "message": self.fault_message,
            "period": self.fault_period,
            "t": self.fault_t,
            "reaction": "hold" if self.holding else "null",
        }

    def fault_text(self) -> str:
        f = self.fault_dict()
        return "none" if f is None else f"{f['code']} at period {f['period']}: {f['message']}"

    # --- trips ---------------------------------------------------------------------------
    def check(self, m: Measurement) -> int:
        """0 if `m` is usable, else the code of the first MEASUREMENT trip (the caller
        trips it with the message from `describe`)."""
        for code, test, _ in self.MEASUREMENT:
            if test(m):
                return code
        return 0

    def describe(self, code: int, m: Measurement) -> str:
        """The message of a measurement trip (built only when it trips)."""
        for c, _, msg in self.MEASUREMENT:
            if c == code:
                return msg(m)
        return FAULT_CODES[code]

    def check_active(self, t: float, v_meas: float) -> tuple[int, str]:
        """While active: (code, message) of the first ACTIVE trip, or (0, "")."""
        for code, test, msg in self.ACTIVE:
            if test(t, v_meas):
                return code, msg(t, v_meas)
        return 0, ""

    def check_motion(self, m: Measurement, active: bool) -> int:
        """F_FROZEN if the measured motion disagrees with the valve flow (plausibility);
        `active`: a good sample while ACTIVE (else the window starts again). A stale
        sample that `max_stale_periods` tolerates repeats an old position: it says nothing
        about motion, so it restarts the window too (else a late bus reads as frozen)."""
        mp = self.motion
        if mp is None:
            return 0
        if not active or self.stale:
            if mp._filled:
                mp.reset()
            return 0
        return F_FROZEN if mp.update(m.x, m.p1, m.p2, self.u_last) else 0

    def diverged(self, ctrl: Controller) -> str:
        """While active, after the law's step: '' or why it diverged (its adaptive
        weights non-finite or beyond weight_max; the command may still look sane)."""
        wmax = self.cfg.weight_max
        if wmax <= 0.0:
            return ""
        peak = ctrl.adaptive_peak()
        if peak <= wmax:
            return ""
        return (f"controller {ctrl.name!r} diverged: adaptive weight |W_hat| = {peak:.3g} "
                f"beyond weight_max {wmax:g}")

    def _nonfinite(self, m: Measurement) -> bool:
        x, p1, p2 = m.x, m.p1, m.p2
        return x - x != 0.0 or p1 - p1 != 0.0 or p2 - p2 != 0.0  # NaN or inf

    def _nonfinite_msg(self, m: Measurement) -> str:
        return f"non-finite measurement: x={m.x}, p1={m.p1}, p2={m.p2}"

    def _status_bits(self, m: Measurement) -> bool:
        return m.status != 0

    def _status_msg(self, m: Measurement) -> str:
        return f"rig status bits 0x{m.status:x}"

    def _stale(self, m: Measurement) -> bool:
        """A sample flagged stale or with the previous seq is tolerated
        `max_stale_periods` times in a row; after start, until the sensors have settled,
        `startup_grace_s` long."""
        if not m.fresh or m.seq == self.last_seq:
            self.stale += 1
            self._fresh_run = 0
            limit = self.cfg.max_stale_periods if self.settled else self.grace_periods
            if self.stale > limit:
                return True
        else:
            self.stale = 0
            if not self.settled:
                self._fresh_run += 1
                self.settled = self._fresh_run >= SETTLED_PERIODS
        self.last_seq = m.seq
        return False

    def _stale_msg(self, m: Measurement) -> str:
        if not self.settled:
            return (f"sensors not settled after start: no fresh measurement for {self.stale} "
                    f"periods (startup_grace_s={self.cfg.startup_grace_s:g}, seq={m.seq})")
        return (
            f"no fresh measurement for {self.stale} periods "
            f"(max_stale_periods={self.cfg.max_stale_periods}, seq={m.seq})"
        )

    def _out_of_range(self, m: Measurement) -> bool:
        if not self.x_lo <= m.x <= self.x_hi:
            return True
        p_lo, p_hi = self.p_lo, self.p_hi
        return not (p_lo <= m.p1 <= p_hi and p_lo <= m.p2 <= p_hi)

    def _range_msg(self, m: Measurement) -> str:
        if not self.x_lo <= m.x <= self.x_hi:
            return (
                f"position x={m.x:.6g} m outside [{self.x_lo:.6g}, {self.x_hi:.6g}] "
                "(stroke +- stroke_margin)"
            )
        return (
            f"pressure p1={m.p1:.6g} Pa, p2={m.p2:.6g} Pa outside "
            f"[{self.p_lo:.6g}, {self.p_hi:.6g}]"
        )

    def overrun_run(self, k: int, total: int, in_a_row: int) -> bool:
        """A run of max_consecutive_overruns late periods ended at period k (`total`,
        `in_a_row`: the loop's overrun counters): True if it is the `overruns` fault
        (ACTIVE: a late command moves the axis); while not active it is counted (health:
        timing), never latched."""
        active = self.state == ACTIVE
        self.timing.run(k, total, in_a_row, active)
        return active

    def freshness(self) -> dict:
        """The freshness judgement, for health."""
        return {
            "settled": self.settled,
            "stale_in_a_row": self.stale,
            "limit": self.cfg.max_stale_periods if self.settled else self.grace_periods,
            "max_stale_periods": self.cfg.max_stale_periods,
            "grace_periods": self.grace_periods,
        }

    def heartbeat(self, t: float) -> None:
        """The host is there at loop time t (a heartbeat, an activation, a new watchdog)."""
        self.hb_last = t

    def set_host_watchdog(self, timeout_s: float | None, t: float) -> None:
        """Arm the host watchdog at `timeout_s` from loop time t (None: disarm it)."""
        self.hb_timeout = 0.0 if timeout_s is None else timeout_s
        self.hb_last = t

    def heartbeat_expired(self, t: float) -> bool:
        return self.hb_timeout > 0.0 and t - self.hb_last > self.hb_timeout

    def _heartbeat_lost(self, t: float, v: float) -> bool:
        return self.heartbeat_expired(t)

    def _heartbeat_msg(self, t: float, v: float) -> str:
        return f"no host heartbeat for {t - self.hb_last:.3f} s (timeout {self.hb_timeout} s)"

    def _too_fast(self, t: float, v: float) -> bool:
        return abs(v) > self.cfg.velocity_trip

    def _velocity_msg(self, t: float, v: float) -> str:
        return (
            f"measured velocity {v:.4g} m/s beyond velocity_trip {self.cfg.velocity_trip} m/s"
        )

    # --- output ----------------------------------------------------------------------------
    def limit(self, u: float) -> float:
        """|u| <= u_max and |u - u_last| <= slew * period, applied to every command."""
        um = self.u_max
        if u > um:
            u = um
        elif u < -um:
            u = -um
        last, step = self.u_last, self.slew_step
        if u > last + step:
            u = last + step
        elif u < last - step:
            u = last - step
        self.u_last = u
        return u

    def null_command(self) -> float:
        """No command this period (valve null, or a write that failed): 0.0, and the next
        command's slew starts from there."""
        self.u_last = 0.0
        return 0.0

    def took_command(self, u: float) -> None:
        """`u` was written by a compiled copy of `limit` (ehss_sim.batch): the next
        command's slew starts from it."""
        self.u_last = u

    def rig_error(self) -> None:
        """A rig I/O error while the safe output is on (counted, never raised)."""
        self.rig_errors += 1

    def hold_u(self, x1: float, x2: float) -> float:
        """The hold law: PD on the last good position (bounded by `limit` afterwards)."""
        u = self.cfg.hold_kp * (self.x_hold - x1) - self.cfg.hold_kd * x2
        return u if math.isfinite(u) else 0.0

    def fault_output(self, ok: bool, x1: float, x2: float) -> float | None:
        """In FAULT: the hold command while a hold can be trusted (a good measurement
        `ok`), else None: the output is null (a hold degrades to null at once)."""
        if self.holding:
            if ok:
                return self.hold_u(x1, x2)
            self.holding = False  # a hold needs a good measurement: degrade to null
            self.safe_output()
        return None


__all__ = [
    "ACTIVE",
    "FAULT",
    "FAULT_CODES",
    "FAULT_INDEX",
    "INACTIVE",
    "SHUTDOWN",
    "STATE_NAMES",
    "TRANSITIONS",
    "UNCONFIGURED",
    "Supervisor",
    "SupervisorConfig",
    "TransitionError",
]
