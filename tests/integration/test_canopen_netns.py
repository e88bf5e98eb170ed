"""Service and CANopen rig emulator in two processes over python-can udp_multicast, inside
a private network namespace the test creates and deletes: `ehss-rt rig-emulator --profile
canopen` and `ehss-rt serve --activate` (the canopen library brings the axis up, the
service walks the valve to ACTIVE and tracks)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from ehss_drivers.canopen_options import parse_canopen_options
from ehss_drivers.cia import EMCY_HEARTBEAT
from ehss_drivers.netns import PrivateNetns
from ehss_drivers.options import UDP_MULTICAST_GROUP
from test_can_netns import RATE, run_pair

from ehss_rt.procs import EHSS_RT

pytestmark = [pytest.mark.netns, pytest.mark.slow]


def write_config(tmp_path: Path, **emulator: Any) -> Path:
    # function across processes, not timing: on a loaded 2-core host either process can
    # be descheduled for tens of ms, so the freshness limit is 100 ms (20 periods), the
    # valve's watch on our heartbeat 1 s
    data = {
        "rig": {"backend": "canopen",
                "options": {"interface": "udp_multicast", "channel": UDP_MULTICAST_GROUP,
                            "rpdo_timeout_ms": 500, "consumer_heartbeat_ms": 1000,
                            "heartbeat_timeout_s": 1.0, "emulator": emulator}},
        "loop": {"rate_hz": RATE},
        "supervisor": {"max_stale_periods": 20},
        "controller": {"name": "pid", "observer_bandwidth": 100.0},
        "reference": {"name": "exp-sine", "params": {"frequency": 0.5}},
        "channel": {"enabled": False},
    }
    p = tmp_path / "canopen.toml"
    p.write_text(tomli_w.dumps(data))
    return p


def test_serve_tracks_through_the_canopen_emulator(netns: PrivateNetns, tmp_path: Path) -> None:
    final, emu_err = run_pair(netns, write_config(tmp_path), 4.0)
    h = final["health"]
    assert h["faults"] == 0, (h["fault_counts"], final["status"]["fault"])
    assert "profile canopen" in emu_err
    rig = h["rig"]
    assert rig["dsm_steps"] == 2  # walked up to ACTIVE; the clean stop took it down:
    assert rig["valve_state"] == "DISABLED" and rig["stop"]["valve_state"] == "DISABLED"
    assert rig["identity"]["valve"]["product_code"] == 0x408
    # most periods fresh; how many exactly is the host's load (measured by bench can, not
    # asserted here); a run of 20 stale periods would have been a fault above
    assert rig["fresh_periods"] > 0.5 * rig["periods"]
    tr = final["tracking"]
    assert tr["samples"] > 2 * RATE
    assert tr["mean_abs_e_mm"] < 1.0  # 5 mm sine at 0.5 Hz, PID at 200 Hz


def test_valve_fault_and_emcy_fault_the_loop(netns: PrivateNetns, tmp_path: Path) -> None:
    # the valve's fault on demand (SIGUSR1), once serve tracks: a fault at a time fixed at
    # the emulator's start came before a loaded host had the service up. serve runs 3 s
    # from its activation: the fault latches within periods of the EMCY, and the rest
    # leaves the emulator 2.5 s to act on the signal (descheduled up to 1.25 s, measured
    # at load 7-9: test_canopen_personalities_netns.py)
    final, _ = run_pair(netns, write_config(tmp_path), 3.0, when_active=signal.SIGUSR1)
    h = final["health"]
    assert h["faults"] == 1, h["fault_counts"]
    assert set(h["fault_counts"]) <= {"rig_read", "rig_status", "stale"}, h["fault_counts"]
    rig = h["rig"]
    assert {"emcy_valve", "valve_fault"} <= set(rig["conditions"]), rig["conditions"]
    assert rig["valve_state"] == "FAULT_DISABLED" and rig["emcy_rx"] >= 1
    assert final["status"]["u"] == 0.0


# A node on the bus, in the namespace: "ready" once its socket is open, then the first
# EMCY of node argv[2] with error code argv[3] (or "timeout" after argv[4] s). The
# valve's heartbeat event (EMCY, fault reaction, NMT state) is one step of the emulator,
# so once its EMCY is on the bus the valve is in the state the restart must find.
_WAIT_EMCY = r"""
import struct, sys, time
from ehss_drivers.bus import open_bus
from ehss_drivers.canopen_options import parse_canopen_options
from ehss_drivers.cia import COB_EMCY
import tomllib
opts = parse_canopen_options(tomllib.load(open(sys.argv[1], "rb"))["rig"]["options"])
node, code, end = int(sys.argv[2]), int(sys.argv[3]), time.monotonic() + float(sys.argv[4])
bus = open_bus(opts)
print("ready", flush=True)
while time.monotonic() < end:
    m = bus.recv(0.1)
    if m is not None and m.arbitration_id == COB_EMCY + node and len(m.data) >= 2 \
            and struct.unpack_from("<H", m.data)[0] == code:
        print(f"emcy 0x{code:04X}", flush=True)
        break
else:
    print("timeout", flush=True)
bus.shutdown()
"""

# the valve's consumer heartbeat time for our heartbeat (0x1016): above the stalls of a
# serve process measured on the loaded 2-core host (509 ms twice in one run, with a
# SCHED_FIFO benchmark beside it), so that the crash is the one event
WATCH_MS = 1500


@pytest.mark.parametrize("personality,fault_state", [("reference", "FAULT_DISABLED"),
                                                     ("fault-hold", "FAULT_HOLD")])
def test_a_killed_service_leaves_the_valve_to_its_heartbeat_watch(
        netns: PrivateNetns, tmp_path: Path, personality: str, fault_state: str) -> None:
    """SIGKILL of `serve` while ACTIVE: no final control word, no NMT, our heartbeat just
    stops. The valve's RPDO deadline is 20 s here, so only its heartbeat watch sees the
    crash: EMCY 0x8130, its fault reaction, NMT pre-operational (0x1029). The next start
    clears it without a reset (a communication error) and says what it found."""
    cfg = write_config(tmp_path, personality=personality)
    data = tomllib.loads(cfg.read_text())
    data["rig"]["options"].update(rpdo_timeout_ms=20000, consumer_heartbeat_ms=WATCH_MS)
    # the crash must come while ACTIVE: a stale run of 21 periods (105 ms) latched before
    # the activation once with the suite's two workers beside (measured); this test is
    # about the valve's reaction, so freshness gets 1 s here
    data["supervisor"]["max_stale_periods"] = int(RATE)
    cfg.write_text(tomli_w.dumps(data))
    emu = subprocess.Popen(netns.cmd([*EHSS_RT, "rig-emulator", "--config", str(cfg),
                                      "--stats"]),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    serve = [*EHSS_RT, "serve", "--config", str(cfg), "--activate", "--json", "--no-channel"]
    # the valve's EMCY 0x8130 seen on the bus (bounded: 30 s from here, the crash's
    # 1.5 s watch far from the 20 s RPDO deadline, so only the watch can react): the
    # restart then finds its reaction
    valve = parse_canopen_options(data["rig"]["options"]).nodes.valve.node_id
    watch = subprocess.Popen(netns.cmd([sys.executable, "-c", _WAIT_EMCY, str(cfg), str(valve),
                                        str(EMCY_HEARTBEAT), "30"]),
                             stdout=subprocess.PIPE, text=True)
    try:
        time.sleep(0.5)
        svc = subprocess.Popen(netns.cmd([*serve, "--duration", "60"]),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert svc.stderr is not None
        lines = []
        for line in svc.stderr:  # until the axis is active (or serve ends: then it fails)
            lines.append(line)
            if "active, tracking" in line:
                break
        assert "active, tracking" in lines[-1], "".join(lines)[-2000:]
        assert watch.stdout is not None and watch.stdout.readline().strip() == "ready"
        time.sleep(0.5)  # tracking, the RPDOs and our heartbeat flowing
        svc.send_signal(signal.SIGKILL)
        svc.wait(10)
        seen = watch.stdout.readline().strip()
        assert seen == "emcy 0x8130", seen
        # the restart is asserted on its bring-up, its walk to ACTIVE and its clean stop:
        # 0.5 s of tracking after the activation (--duration counts from there)
        again = subprocess.run(netns.cmd([*serve, "--duration", "0.5"]), capture_output=True,
                               text=True, timeout=90)
        time.sleep(0.5)
    finally:
        if watch.poll() is None:
            watch.kill()
        watch.communicate(timeout=10)
        if emu.poll() is None:
            emu.terminate()
        out, _ = emu.communicate(timeout=10)
    stats = json.loads(out.strip().splitlines()[-1])
    lost = stats["heartbeat_lost"]
    assert len(lost) == 1 and lost[0].startswith("valve@"), stats
    silent = float(lost[0].split("silent ")[1].split(" ms")[0])
    assert silent >= WATCH_MS, lost  # its consumer time, never earlier
    assert stats["emcy_log"][0].startswith("0x8130"), stats["emcy_log"]  # not 0x8250
    assert fault_state in stats["state_log"], stats["state_log"]
    # the restart: found and cleared the fault, walked to ACTIVE, stopped cleanly
    final = json.loads(again.stdout.strip().splitlines()[-1])
    # 3: the restarted axis faulted (which fault is allowed: below)
    assert again.returncode == (3 if final["health"]["faults"] else 0), again.stderr[-2000:]
    rig = final["health"]["rig"]
    found = "; ".join(rig["bringup"])
    assert f"found in {fault_state}" in found and "0x8130 heartbeat" in found, found
    h = final["health"]
    if h["faults"] == 0:  # walked to ACTIVE again
        assert "ACTIVE" in stats["state_log"][stats["state_log"].index(fault_state):]
    else:  # only the host's scheduler may stop that (as test_canopen_personalities_netns)
        msg = str(h["last_fault"])
        assert any(k in msg for k in ("stale", "overrun", "heartbeat_lost_")), msg
    assert rig["stop"]["valve_state"] == "DISABLED", rig["stop"]
    assert "valve consumer heartbeat off" in rig["stop"]["steps"], rig["stop"]
    assert stats["valve_state"] == "DISABLED"
