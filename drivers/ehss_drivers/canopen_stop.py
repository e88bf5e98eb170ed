"""The stop sequence's SDO part (after the cyclic path has had the valve confirm its final
control word, see CanopenRig._close_io), in this order:

1. every device that watches our heartbeat (0x1016) stops watching it (sub written 0;
   the cyclic path did so first thing, this confirms it): our heartbeat ends with this
   process, deliberately, and a device that still watched it would take that for a crash
   (its error behaviour, the valve's fault reaction);
2. the valve's RPDO deadline off (0x1400:05 = 0; the cyclic path disarmed it already,
   before its final control word, this confirms it): our RPDOs stop now, deliberately;
3. NMT enter pre-operational, valve first, then the sensors: no PDOs, heartbeats go on;
4. the valve's status word 0x6041 read by SDO; were it still HOLD or ACTIVE (a final
   RPDO lost), control word DISABLED by SDO (0x6040) and read again.

Every step is best effort (a dead bus must not hang or fail a stop); the report says what
each step found, and the valve's final state.
"""

from __future__ import annotations

from typing import Any

import can

from ehss_drivers import cia
from ehss_drivers.canopen_bringup import Axis
from ehss_drivers.canopen_options import CanopenRigOptions
from ehss_drivers.canopen_sdo import Session
from ehss_rt.rig import RigError


def shut_down(bus: can.BusABC, opts: CanopenRigOptions, axis: Axis) -> dict[str, Any]:
    report: dict[str, Any] = {"steps": [], "valve_state": "unknown"}
    steps: list[str] = report["steps"]
    with Session(bus) as s:
        for role, od in axis.ods.items():
            s.add(role, axis.node_ids[role], od, opts.sdo_timeout_s)
        valve = s.nodes["valve"]
        for role, sub in axis.watch.items():
            try:
                s.nodes[role].write(cia.OD_CONSUMER_HEARTBEAT, sub, 0, "consumer heartbeat off")
                steps.append(f"{role} consumer heartbeat off (confirmed)")
            except RigError as exc:
                steps.append(f"{role} consumer heartbeat not disabled: {exc.message}")
        if opts.rpdo_timeout_ms and valve.has(0x1400, 5):
            try:
                valve.write(0x1400, 5, 0, "RPDO1 deadline off")
                steps.append("valve RPDO deadline off")
            except RigError as exc:
                steps.append(f"valve RPDO deadline not disabled: {exc.message}")
        for role in s.nodes:  # valve first (dict order of the bring-up)
            s.nmt(role, cia.NMT_PRE_OPERATIONAL)
        steps.append(f"NMT pre-operational: {', '.join(s.nodes)}")
        try:
            sw = int(valve.read(cia.OD_STATUS_WORD, 0, "status word"))
            if sw & cia.STATE_MASK in (cia.SW_HOLD, cia.SW_ACTIVE):
                valve.write(cia.OD_CONTROL_WORD, 0, cia.CW_DISABLED, "control word DISABLED")
                steps.append(f"valve was {cia.valve_state(sw)}: control word DISABLED by SDO")
                sw = int(valve.read(cia.OD_STATUS_WORD, 0, "status word"))
            report["valve_state"] = cia.valve_state(sw)
            report["status_word"] = sw
        except RigError as exc:
            steps.append(f"valve state not read: {exc.message}")
    return report
