"""`ehss-rt rig-emulator`: its arguments; the run is ehss_rt.apps.emulator.run."""

from __future__ import annotations

import argparse

from ehss_rt.cli.lazy import runner


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "rig-emulator",
        help="simulated plant behind the CAN frames (valve + sensor nodes)",
        description="The simulated plant behind the valve's and the sensor's CAN frames, as "
        "a stand-in for a real axis: point `ehss-rt serve` at the same config to close "
        "the loop over CAN; faults can be injected to test the service's reactions. "
        "On demand, once the test is ready for them: SIGUSR2 stops the heartbeats, "
        "SIGUSR1 makes the canopen valve detect its device fault.",
    )
    p.add_argument("--config", required=True,
                   help="the service's TOML config ([rig] backend can or canopen)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long")
    p.add_argument("--stats", action="store_true", help="print a JSON line of counters at exit")
    p.add_argument("--profile", choices=["dbc", "canopen"], default=None,
                   help="dbc: the project's DBC frames (backend can); canopen: CiA 408 valve + "
                   "CiA 406/404 sensors (backend canopen); default: from rig.backend")
    g = p.add_argument_group("fault injection (override [rig.options.emulator.faults])")
    g.add_argument("--drop", type=float, help="drop this fraction of frames (0..1)")
    g.add_argument("--delay-s", type=float, help="send the sensor frames this late [s]")
    g.add_argument("--freeze", action="append", choices=["position", "p1", "p2", "force"],
                   help="freeze this sensor value (repeatable)")
    g.add_argument("--faults-after-s", type=float, help="drop/delay/freeze start after [s]")
    g.add_argument("--stop-heartbeat-after-s", type=float, help="stop heartbeats after [s]")
    g.add_argument("--die-after-s", type=float, help="exit abruptly after [s]")
    g.add_argument("--stuck-u", type=float,
                   help="valve spool stuck at this input [V] from --faults-after-s on")
    g.add_argument("--wrong-identity", action="append", choices=["valve", "position", "pressure"],
                   help="canopen: this node answers 0x1018 with a wrong product code")
    g.add_argument("--refuse-mapping", action="append",
                   choices=["valve", "position", "pressure"],
                   help="canopen: this node aborts PDO mapping writes (0x06040041)")
    g.add_argument("--valve-fault-after-s", type=float,
                   help="canopen: the valve detects a device fault (EMCY 0xFF00) after [s]")
    g.add_argument("--initial-valve-state", choices=["INIT", "FAULT_DISABLED", "FAULT_HOLD",
                                                     "ACTIVE"],
                   help="canopen: the valve's state at power on (as a previous master left it)")
    g.add_argument("--valve-local", choices=["off", "selectable", "fixed"],
                   help="canopen: the valve in local mode at power on (0x604F = 1); "
                   "selectable: the bus may take control, fixed: a local switch holds it")
    p.add_argument("--personality", default=None,
                   help="canopen: vendor behaviours, comma-separated: reference, fault-hold, "
                   "fixed-mapping, timer-sync, timer-fixed, position-2um, pressure-2dec, "
                   "no-rtr, position-6020, pressure-1ch (docs/canopen.md)")
    p.set_defaults(func=runner("ehss_rt.apps.emulator", "run"))
