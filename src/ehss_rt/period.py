"""One period's maths, shared by the service and the offline runner (ehss_sim.study):
estimate -> reference -> control -> limit, and the start-up that leads into it.

    observe(m)   x1 = measured x, x3 = (p1 - p2) A (nominal A), x2 from the estimator;
                 the measured velocity dx/dt over the rig's own timestamps (for the
                 supervisor's velocity trip: unlike the estimate, it stays right across
                 a late period)
    control(t)   reference selector -> controller slot (with the bumpless fade)
    limit        Supervisor.limit (|u| <= u_max, slew), by the caller

The service wraps it in its I/O (rig.read, supervisor checks, rig.write, telemetry);
the offline runner in the simulated plant. Both start the same way: `observe` from the
first good sample (the estimator starts there), `activate` (hold the measured position,
the law reset with the valve at null), `start` (a trajectory from loop time t0).

Everything per period is plain floats on preallocated records (State, RefSample): no
allocation, no lookups beyond attributes. While nothing changes (no command, no end,
no switch), `control` is just two calls (`steady`), which a batch binds to locals.
"""

from __future__ import annotations

from collections.abc import Callable

from ehss_rt.config import Config
from ehss_rt.controller_slot import ControllerSlot
from ehss_rt.estimator import StateEstimator
from ehss_rt.reference.selector import REF_TRAJ, ReferenceSelector, Trajectory
from ehss_rt.rig import Measurement
from ehss_rt.signals import RefSample, State
from ehss_rt.supervisor import Supervisor

Sampler = Callable[[float, RefSample], None]  # reference: (t, out) -> None
Stepper = Callable[[State, RefSample], float]  # law: (state, reference) -> u


class Period:
    """The estimator, the reference selector and the controller slot, stepped as one
    period (module docstring). Loop thread only; the supervisor is the caller's."""

    def __init__(
        self, config: Config, dt: float, sup: Supervisor, controller: str | None = None
    ) -> None:
        self.dt = dt
        self.sup = sup
        self.A = config.nominal.A  # x3 = (p1 - p2) A, nominal piston area
        self.estimator = StateEstimator(config.nominal, dt, config.controller.observer_bandwidth)
        self.selector = ReferenceSelector(config.supervisor)
        self.slot = ControllerSlot(config, dt, controller)
        self.s = State()
        self.r = RefSample()
        self.ready = False  # the estimator has a good sample to start from
        self.x_good = 0.0  # last good measured position (hold target)
        self.v_meas = 0.0  # dx/dt from consecutive fresh samples and their rig timestamps
        self.t_prev = 0.0
        self.seq_prev = -1

    def observe(self, m: Measurement) -> None:
        """A good sample: the state estimate and the measured velocity."""
        s = self.s
        x = m.x
        x3 = (m.p1 - m.p2) * self.A
        if self.ready:
            self.estimator.update(x, x3, s)
            # a stale sample the supervisor tolerates repeats the last x under a new
            # stamp: the velocity waits for the next fresh one and spans the whole gap
            # (else the motion of a stale run would count as one period's)
            dtm = m.t - self.t_prev
            if m.fresh and m.seq != self.seq_prev and dtm > 0.0:
                self.v_meas = (x - self.x_good) / dtm
                self.t_prev = m.t
        else:
            self.estimator.reset(x, x3)
            self.estimator.update(x, x3, s)
            self.ready = True
            self.v_meas = 0.0
            self.t_prev = m.t
        self.seq_prev = m.seq
        self.x_good = x

    def lost(self) -> None:
        """A bad sample: the estimator restarts from the next good one."""
        self.ready = False

    def control(self, t: float) -> float:
        """The reference at loop time t and the law's command (before the limit)."""
        self.selector.sample(t, self.r)
        return self.slot.step(self.s, self.r, self.sup.u_last)

    def steady(self) -> tuple[Sampler, Stepper] | None:
        """What `control` reduces to while nothing changes: the running trajectory's
        sample at trajectory time t - t0 and the law's step, when the trajectory has no
        end and no switch (reset or fade) is pending; None otherwise. A batch that
        issues no commands (the offline runner) steps these two directly; a compiled or
        vectorised kernel can replace them one for one. tests/integration/test_parity.py
        checks them against the service's `control`, sample by sample."""
        sel, slot = self.selector, self.slot
        traj = sel.traj
        if sel.mode != REF_TRAJ or traj is None or traj.duration is not None:
            return None
        if slot.arm or slot.old is not None:
            return None
        return traj.ref.sample, slot.ctrl.step

    # --- start-up (loop thread, between periods) -----------------------------------------
    def activate(self, t: float) -> None:
        """Hold the measured position; the law starts from it with the valve at null."""
        self.selector.hold(self.s.x1)
        self.selector.sample(t, self.r)
        self.slot.activate(self.s, self.r)  # Supervisor.transition("activate") nulls u_last

    def start(self, traj: Trajectory, t0: float) -> None:
        """Run `traj` from loop time t0 (the next period samples it at t - t0)."""
        self.selector.start(traj, t0)


__all__ = ["Period"]
