"""Smoke checks of real SocketCAN on vcan0 (run by tests/vcan/run-suite.sh -k smoke).

They show the harness gives the functional CAN tests what they need: python-can's
socketcan interface, can-utils interoperating with python-can in both directions, and
multiprocessing (semaphores in /dev/shm) with a child process on the bus.
Timeouts are generous: under QEMU/TCG one python-can frame costs about 1 ms.
"""

from __future__ import annotations

import multiprocessing as mp
import re
import subprocess
import time
from pathlib import Path

import can
import pytest
from can_ready import can_receivers, wait_bound

pytestmark = pytest.mark.vcan

RX_TIMEOUT_S = 5.0
# candump -L line: "(1702500000.123456) vcan0 123#DEADBEEF"
_LOG_LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3}|[0-9A-F]{8})#([0-9A-F]*)$")


def _recv_matching(bus: can.BusABC, arbitration_id: int, timeout_s: float) -> can.Message | None:
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and msg.arbitration_id == arbitration_id:
            return msg
    return None


def _capture_one(channel: str, send_once, timeout_s: float = 20.0) -> str:
    """Start `candump -L -n 1`, wait until its socket is bound, send_once(), its line.

    candump prints no "ready"; the kernel shows it: its raw socket appears in
    /proc/net/can/rcvlist_all for the device when it binds, and from then on every
    frame on the device is queued to it. One send, no repeat."""
    before = can_receivers(channel)
    dump = subprocess.Popen(
        ["candump", "-L", "-n", "1", channel],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_bound(dump, channel, before, timeout_s)
        send_once()
        try:
            out, err = dump.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f"candump, bound, logged no frame on {channel} within {timeout_s} s")
        assert dump.returncode == 0, f"candump exit {dump.returncode}: {err}"
        return out.strip()
    finally:
        if dump.poll() is None:
            dump.kill()
            dump.wait()


def test_smoke_python_can_socketcan_send_receive(vcan_channel: str) -> None:
    tx = can.Bus(interface="socketcan", channel=vcan_channel)
    rx = can.Bus(interface="socketcan", channel=vcan_channel)
    try:
        sent = [
            can.Message(
                arbitration_id=0x100 + i, data=bytes([i, 255 - i, 0xA5]), is_extended_id=False
            )
            for i in range(20)
        ]
        sent.append(
            can.Message(
                arbitration_id=0x1ABCDE0F,
                data=b"\x01\x02\x03\x04\x05\x06\x07\x08",
                is_extended_id=True,
            )
        )
        for msg in sent:
            tx.send(msg, timeout=1.0)
        got = []
        deadline = time.monotonic() + RX_TIMEOUT_S
        while len(got) < len(sent) and time.monotonic() < deadline:
            msg = rx.recv(timeout=0.5)
            if msg is not None:
                got.append(msg)
        assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
            (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in sent
        ]
        assert all(m.channel == vcan_channel for m in got)
    finally:
        tx.shutdown()
        rx.shutdown()


def test_smoke_candump_captures_cansend_and_python_can_sees_it(
    vcan_channel: str, can_utils: dict[str, str]
) -> None:
    with can.Bus(interface="socketcan", channel=vcan_channel) as bus:

        def cansend() -> None:
            subprocess.run(
                [can_utils["cansend"], vcan_channel, "123#DEADBEEF"], check=True, timeout=10
            )

        line = _capture_one(vcan_channel, cansend)
        m = _LOG_LINE.match(line)
        assert m is not None, f"unexpected candump -L line: {line!r}"
        assert (m.group(2), m.group(3), m.group(4)) == (vcan_channel, "123", "DEADBEEF")

        msg = _recv_matching(bus, 0x123, RX_TIMEOUT_S)
        assert msg is not None, "python-can did not see the frame cansend sent"
        assert not msg.is_extended_id
        assert msg.dlc == 4
        assert bytes(msg.data) == bytes.fromhex("DEADBEEF")


def test_smoke_candump_reads_python_can_frames(
    vcan_channel: str, can_utils: dict[str, str]
) -> None:
    with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
        frame = can.Message(
            arbitration_id=0x1ABCDE0F, data=bytes.fromhex("0011223344556677"), is_extended_id=True
        )
        line = _capture_one(vcan_channel, lambda: bus.send(frame, timeout=1.0))
    m = _LOG_LINE.match(line)
    assert m is not None, f"unexpected candump -L line: {line!r}"
    assert (m.group(3), m.group(4)) == ("1ABCDE0F", "0011223344556677")


def _child_echo(channel: str, ready: mp.synchronize.Event, stop: mp.synchronize.Event) -> None:
    """Child process: answer every 0x200 frame with 0x201 carrying the data reversed."""
    with can.Bus(
        interface="socketcan", channel=channel, can_filters=[{"can_id": 0x200, "can_mask": 0x7FF}]
    ) as bus:
        ready.set()
        while not stop.is_set():
            msg = bus.recv(timeout=0.1)
            if msg is not None:
                bus.send(
                    can.Message(
                        arbitration_id=0x201, data=bytes(msg.data)[::-1], is_extended_id=False
                    )
                )


def test_smoke_multiprocessing_child_on_vcan(vcan_channel: str) -> None:
    # Event = POSIX semaphore in /dev/shm: fails if the VM lacks that tmpfs.
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    child = ctx.Process(target=_child_echo, args=(vcan_channel, ready, stop), daemon=True)
    child.start()
    try:
        assert ready.wait(timeout=60), "child process did not open its Bus within 60 s"
        with can.Bus(
            interface="socketcan",
            channel=vcan_channel,
            can_filters=[{"can_id": 0x201, "can_mask": 0x7FF}],
        ) as bus:
            for i in range(5):
                bus.send(
                    can.Message(
                        arbitration_id=0x200, data=bytes([i, 1, 2, 3]), is_extended_id=False
                    )
                )
                reply = _recv_matching(bus, 0x201, RX_TIMEOUT_S)
                assert reply is not None, f"no echo from the child for frame {i}"
                assert bytes(reply.data) == bytes([3, 2, 1, i])
    finally:
        stop.set()
        child.join(timeout=10)
        if child.is_alive():
            child.kill()
            child.join()
    assert child.exitcode == 0


@pytest.mark.slow
def test_smoke_run_suite_takes_the_native_path_where_vcan0_exists(vcan_channel: str) -> None:
    # Here (a host or the VM with vcan0 up) run-suite.sh must run pytest directly.
    # --co only collects, so this does not recurse into a full second run.
    here = Path(__file__).resolve().parent
    # Collect only this file: importing the other suites' modules costs minutes of TCG.
    others = [
        f"--ignore={p}" for p in sorted(here.glob("test_*.py")) if p.name != Path(__file__).name
    ]
    r = subprocess.run(
        [
            "bash",
            str(here / "run-suite.sh"),
            "--co",
            "-q",
            "-p",
            "no:hypothesispytest",
            "-k",
            "smoke_python_can",
            *others,
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "vcan suite: vcan0 present on this host, running without a VM" in r.stdout
    assert "test_smoke_python_can_socketcan_send_receive" in r.stdout
