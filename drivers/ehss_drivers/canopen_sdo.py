"""SDO access to the axis' nodes through the ``canopen`` library, for bring-up and for the
stop sequence: a ``canopen.Network`` on our bus fed by a thread of ours (``Session``), and
one node's reads and writes that name node, object and abort code in every error
(``SdoNode``). The library does the transfers (expedited or segmented, e.g. 0x1008)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from ehss_drivers import cia
from ehss_rt.rig import RigError

ABORT_READ_ONLY = 0x06010002  # "Attempt to write a read only object"
ABORT_VALUE_RANGE = 0x06090030  # "Value range of parameter exceeded"


def abort_text(code: int) -> str:
    """An SDO abort code by its CiA 301 name (the library's table)."""
    return f"0x{code:08X} ({SdoAbortedError.CODES.get(code, 'unknown abort code')})"


class SdoNode:
    """One remote node; every SDO access names itself in its error."""

    def __init__(self, role: str, node: canopen.RemoteNode, timeout: float) -> None:
        self.role, self.node = role, node
        node.sdo.RESPONSE_TIMEOUT = timeout
        # one attempt: the library counts attempts down to 0 from here (0 = for ever)
        node.sdo.MAX_RETRIES = 1
        self.bootups = 0  # boot-up messages seen since bring-up began
        self.hb_state: int | None = None  # the state in its latest heartbeat

    def where(self) -> str:
        return f"{self.role} node {self.node.id}"

    def fail(self, exc: Exception, verb: str, index: int, sub: int, what: str) -> RigError:
        obj = f"0x{index:04X}:{sub:02X} ({what})"
        if isinstance(exc, SdoAbortedError):
            err = RigError("sdo_abort", f"{self.where()}: SDO abort {abort_text(exc.code)} "
                           f"{verb} {obj}; valve left disabled")
            err.abort_code = exc.code  # type: ignore[attr-defined]
            return err
        if isinstance(exc, SdoCommunicationError):
            return RigError("node_missing", f"{self.where()}: no SDO answer {verb} {obj} "
                            f"({exc}); valve left disabled")
        return RigError("bringup", f"{self.where()}: {verb} {obj}: {type(exc).__name__}: "
                        f"{exc}; valve left disabled")

    def _var(self, index: int, sub: int) -> Any:
        obj = self.node.sdo[index]
        return obj if sub == 0 and not hasattr(obj, "__getitem__") else obj[sub]

    def read(self, index: int, sub: int, what: str) -> Any:
        try:
            return self._var(index, sub).raw
        except (SdoAbortedError, SdoCommunicationError, KeyError, ValueError) as exc:
            raise self.fail(exc, "reading", index, sub, what) from None

    def write(self, index: int, sub: int, value: Any, what: str) -> None:
        try:
            self._var(index, sub).raw = value
        except (SdoAbortedError, SdoCommunicationError, KeyError, ValueError) as exc:
            raise self.fail(exc, "writing", index, sub, what) from None

    def has(self, index: int, sub: int = 0) -> bool:
        od = self.node.object_dictionary
        if index not in od:
            return False
        obj = od[index]
        return sub == 0 or (hasattr(obj, "subindices") and sub in obj.subindices)

    def writable(self, index: int, sub: int = 0) -> bool:
        """What the EDS says (a device may still refuse: the write's abort is the truth)."""
        if not self.has(index, sub):
            return False
        obj: Any = self.node.object_dictionary[index]
        var = obj if sub == 0 and not hasattr(obj, "subindices") else obj[sub]
        return bool(var.writable)


class _Pump(threading.Thread):
    """Feeds the bus to the library (``Network.notify``, the library's entry for a
    caller-owned bus). Joined without a timeout before the cyclic path takes the bus, so
    no second reader can ever take a frame from it (a python-can Notifier is stopped with
    a timeout, and a reader left behind would steal TPDOs)."""

    def __init__(self, bus: can.BusABC, network: canopen.Network) -> None:
        super().__init__(name="canopen-sdo", daemon=True)
        self.bus, self.network = bus, network
        self.done = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while not self.done.is_set():
                msg = self.bus.recv(0.02)
                if msg is not None and not msg.is_error_frame and not msg.is_extended_id:
                    self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        except BaseException as exc:  # reported by close(), never lost
            self.error = exc


class Session:
    """The library on our bus for a while: ``with Session(bus) as s: s.add(...)``."""

    def __init__(self, bus: can.BusABC) -> None:
        self.network = canopen.Network(bus)  # our bus; no notifier of the library's
        self.pump = _Pump(bus, self.network)
        self.nodes: dict[str, SdoNode] = {}

    def __enter__(self) -> Session:
        self.pump.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.pump.done.set()
        self.pump.join()  # the cyclic path is the bus' only reader from now on
        if self.pump.error is not None and exc[0] is None:
            raise RigError("bringup", f"bus read during SDO session: "
                           f"{type(self.pump.error).__name__}: {self.pump.error}") from None

    def add(self, role: str, node_id: int, od: canopen.ObjectDictionary,
            timeout: float) -> SdoNode:
        n = SdoNode(role, self.network.add_node(node_id, od), timeout)
        n.node.nmt.add_heartbeat_callback(_count_bootups(n))
        self.nodes[role] = n
        return n

    def nmt(self, role: str, command: int) -> None:
        self.nodes[role].node.nmt.send_command(command)


def _count_bootups(n: SdoNode) -> Callable[[int], None]:
    def seen(state: int) -> None:
        n.hb_state = state
        if state == cia.HB_BOOTUP:
            n.bootups += 1

    return seen
