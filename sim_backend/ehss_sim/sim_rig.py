"""The in-process simulated rig: the plant of ehss_sim.plant behind the Rig interface.

Two modes (``[rig.options] mode``):

- ``lockstep``: the plant advances exactly one loop period per `write`, with the command
  just written held over it (zero-order hold). Deterministic; used by tests and fast runs.
- ``realtime``: the plant integrates wall-clock time, as a real rig does. Each `read`
  first advances the plant from the previous read to now with the command that was
  last written held, so a late period shows up in the physics (a longer interval with
  the old command). Long gaps are integrated in steps of at most one period, capped at
  `max_gap_s` (a debugger pause does not make the next read take seconds). Like a
  digital servo valve with a setpoint receive timeout, the simulated valve holds the
  last command for at most `valve_timeout_s` after the last write, then goes to null.
- ``auto`` (default): the loop's mode (``[loop] mode``).

Time spent integrating and sampling the plant is kept in `plant_s` (seconds, the last
read + write), so the service can report it apart from the controller's compute time:
on a real rig the physics costs the controller nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ehss_rt.errors import first_error
from ehss_rt.rig import Command, Measurement, Rig
from ehss_sim.drill import FaultDrill
from ehss_sim.plant import Plant
from ehss_sim.sim_rig_faults import SimFault

if TYPE_CHECKING:
    from ehss_rt.config import Config


class SimRigOptions(BaseModel):
    """``[rig.options]`` for backend = "sim"."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["auto", "lockstep", "realtime"] = Field(
        "auto", description="auto follows [loop] mode"
    )
    seed: int = Field(0, ge=0, description="plant noise seed")
    y0: float = Field(0.0, ge=-10.0, le=10.0, description="initial piston position [m]")
    max_gap_s: float = Field(
        0.5, gt=0.0, le=60.0, description="realtime: longest wall-clock gap integrated [s]"
    )
    valve_timeout_s: float = Field(
        0.05,
        ge=0.0,
        le=10.0,
        description="realtime: the valve drops to null when no command came for this long "
        "(a CiA 408 valve's setpoint receive timeout); 0 = never",
    )
    fault_file: str | None = Field(
        None, description="fault drill: a file whose appearance arms a fault for the next "
        "sample(s) via SimRig.inject (ehss_sim.drill; for rehearsing a fault from the console)"
    )


class SimRig(Rig):
    name = "sim"

    def __init__(
        self,
        plant: Plant,
        period: float,
        mode: Literal["lockstep", "realtime"] = "lockstep",
        y0: float = 0.0,
        max_gap_s: float = 0.5,
        valve_timeout_s: float = 0.05,
    ) -> None:
        self.plant = plant
        # the wall clock realtime mode integrates [s]; a test may put a fake one here
        self.clock: Callable[[], float] = time.perf_counter
        self.period = period
        self.mode = mode
        self.y0 = y0
        self.max_gap_s = max_gap_s
        self.valve_timeout_s = valve_timeout_s
        self._t_write = 0.0
        self.valve_timeouts = 0
        self._m = Measurement()
        self._u = 0.0  # the command the valve currently holds
        self._t_last = 0.0
        self.plant_s = 0.0
        self.reads = 0
        self.writes = 0
        self.safe_outputs = 0
        self.gaps_capped = 0
        self.max_gap = 0.0
        self.drill: FaultDrill | None = None
        self.fault: SimFault | None = None  # injected fault (ehss_sim.sim_rig_faults)

    simulates_physics = True  # plant_s is the plant's share of each period

    @classmethod
    def from_config(cls, config: Config) -> SimRig:
        from ehss_rt.config import ConfigError

        try:
            opts = SimRigOptions.model_validate(config.rig.options)
        except ValidationError as exc:
            key, msg = first_error(exc, "rig.options")
            raise ConfigError(f"{key}: {msg}") from None
        mode = config.loop.mode if opts.mode == "auto" else opts.mode
        plant = Plant(config.plant, config.disturbance, config.sensor, seed=opts.seed)
        rig = cls(plant, config.loop.period, mode, opts.y0, opts.max_gap_s, opts.valve_timeout_s)
        if opts.fault_file:
            rig.drill = FaultDrill(opts.fault_file)
        return rig

    def _open_io(self) -> None:
        self.plant.reset(self.y0)
        self._u = 0.0
        self._t_last = self._t_write = self.clock()

    def _read(self) -> Measurement:
        c = time.perf_counter()
        if self.mode == "realtime":
            now = self.clock()
            gap = now - self._t_last
            self._t_last = now
            if gap > self.max_gap:
                self.max_gap = gap
            if gap > self.max_gap_s:
                gap = self.max_gap_s
                self.gaps_capped += 1
            u = self._u
            to = self.valve_timeout_s
            if to > 0.0 and u != 0.0:
                held = self._t_write + to - (now - gap)  # command still held this long
                if held < gap:
                    self._advance(u, max(0.0, held))
                    gap -= max(0.0, held)
                    u = self._u = 0.0  # the valve's receive timeout: spool to null
                    self.valve_timeouts += 1
            self._advance(u, gap)
        m = self._m
        self.plant.measure(m)  # refills t, seq, x, p1, p2, force
        m.fresh, m.status = True, 0  # a healthy device: undoes an ended fault's flags
        if self.drill is not None and (d := self.drill.poll()) is not None:
            self.inject(d[0], d[1], samples=d[2])
        n = self.reads
        self.reads = n + 1  # counted before a fault hook that may raise: one per period
        f = self.fault
        if f is not None:
            if f.first_read < 0:
                f.first_read = n  # = the loop period that first sees the fault
            f.on_read(m)
            if f.spent:  # a bounded fault (a drill): the next samples are good again
                self.fault = None
        self.plant_s = time.perf_counter() - c
        return self._m

    def _advance(self, u: float, gap: float) -> None:
        """Integrate `gap` seconds with u held, long gaps in steps of one period."""
        p, h = self.plant, self.period
        while gap > 1.5 * h:
            p.step(u, h)
            gap -= h
        if gap > 0.0:
            p.step(u, gap)

    def _write(self, command: Command) -> None:
        u = command.u if command.enable else 0.0
        if self.fault is not None:
            u = self.fault.valve(u)
        self._u = u
        self._t_write = self.clock() if self.mode == "realtime" else 0.0
        self.writes += 1
        if self.mode == "lockstep":
            c = time.perf_counter()
            self.plant.step(u, self.period)
            self.plant_s += time.perf_counter() - c

    def inject(self, kind: str, value: float = 0.0, samples: int = 0) -> SimFault:
        """Arm one fault (ehss_sim.sim_rig_faults) from now on, for `samples` reads
        (0 = until `clear_faults`); replaces any other."""
        f = SimFault(kind, value, samples)
        self.fault = f
        return f

    def clear_faults(self) -> None:
        self.fault = None

    def _safe_output(self) -> None:
        # the valve's own null: spool centred regardless of what the loop does next
        # (a stuck spool stays stuck: that is what makes it a fault)
        self.safe_outputs += 1
        if self.fault is not None and self.fault.kind == "stuck_valve":
            return
        self._u = 0.0

    def _close_io(self) -> None:
        self._u = 0.0

    def stats(self) -> dict[str, Any]:
        return {
            "backend": "sim",
            "mode": self.mode,
            "reads": self.reads,
            "writes": self.writes,
            "safe_outputs": self.safe_outputs,
            "plant_t": self.plant.t,
            "max_gap_ms": round(self.max_gap * 1e3, 3),
            "gaps_capped": self.gaps_capped,
            "valve_timeouts": self.valve_timeouts,
            **({"drills": self.drill.drills} if self.drill is not None else {}),
        }
