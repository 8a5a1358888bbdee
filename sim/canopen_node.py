"""What every emulated CANopen slave here shares: ``EmulatedNode``.

A ``canopen.LocalNode`` joined to a ``canopen.Network`` it is given (shared with other emulated
nodes) or makes on a python-can bus; boot-up and NMT run by the node itself (CiA 301), so that
its heartbeat can follow its own time base: ``heartbeat_clock="sync"`` (lockstep runs repeat
exactly) or ``"wall"`` (a thread: the emulator, whose master may be silent); canopen's
wall-clock heartbeat task, which a write of 0x1017 would start, is taken off. Frames go out
through ``_send``, which counts a failed send instead of raising into the bus thread.

Fault injection shared by all: ``stop_heartbeat`` / ``resume_heartbeat``, ``stop_tpdo`` /
``resume_tpdo``, ``send_malformed(n, kind)`` (``heartbeat_dlc``, ``emcy_dlc`` and the node's own).

A subclass gives ``_load(index, sub=0)`` (the object's value), ``_on_sync`` and ``_wall_heartbeat``
(the thread's body); it may add subscriptions (``_subscriptions``, ``_on_join``), work at boot and at an
NMT reset (``_boot``, ``_on_nmt_reset``), on an NMT state change (``_on_nmt_state``) and at stop
(``_on_stop``). Used by ``sim.cia402_drive.SimCia402Drive`` and
``sim.cia404_sensor_device.SimCia404Sensor``.
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import can
import canopen
from rwdither.drivers import cia402 as C

log = logging.getLogger(__name__)

#: the counters every node keeps (a subclass adds its own)
BASE_COUNTERS = ("sync_rx", "tpdo_tx", "heartbeat_tx", "emcy_tx", "nmt_rx", "malformed_rx", "send_errors")


class EmulatedNode:
    """An emulated CANopen slave (see the module docstring). ``kind`` names it in logs and in its
    heartbeat thread's name ("drive", "sensor")."""

    kind = "node"

    def __init__(self, network_or_bus: canopen.Network | can.BusABC, node_id: int,
                 node: canopen.LocalNode, *, heartbeat_clock: str = "sync",
                 counters: tuple[str, ...] = ()) -> None:
        if heartbeat_clock not in ("sync", "wall"):
            raise ValueError(f"heartbeat_clock must be 'sync' or 'wall', got {heartbeat_clock!r}")
        if isinstance(network_or_bus, canopen.Network):
            self.network, self._own_network = network_or_bus, False
        elif isinstance(network_or_bus, can.BusABC):
            self.network, self._own_network = canopen.Network(network_or_bus), True
        else:
            raise TypeError("network_or_bus must be a canopen.Network or a python-can bus")
        self.node_id = int(node_id)
        self.heartbeat_clock = heartbeat_clock
        self.node = node
        # NMT and the heartbeat run here (on the node's time or a thread), not on canopen's timer
        if node.nmt.on_write in node._write_callbacks:
            node._write_callbacks.remove(node.nmt.on_write)
        self._lock = threading.RLock()
        self.counters: dict[str, int] = {k: 0 for k in dict.fromkeys(BASE_COUNTERS + counters)}
        self._nmt: int = C.NMT_BOOTUP
        self._hb_stopped = False
        self._tpdo_stopped = False
        self._started = False
        self._wall_stop = threading.Event()
        self._wall_thread: threading.Thread | None = None

    # ---------------------------------------------------------------- what a subclass gives
    def _load(self, index: int, sub: int = 0) -> Any:
        raise NotImplementedError

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        raise NotImplementedError

    def _wall_heartbeat(self) -> None:
        raise NotImplementedError

    def _subscriptions(self) -> list[tuple[int, Callable[..., Any]]]:
        """(COB-ID, handler) pairs the node listens to while started: NMT and SYNC."""
        return [(C.COB_NMT, self._on_nmt), (C.COB_SYNC, self._on_sync)]

    def _on_join(self) -> None:
        """At ``start``, once the node is on the network (canopen subscribed its handlers) and
        before the node's own subscriptions."""

    def _on_stop(self) -> None:
        """Extra clean-up at ``stop`` (after the subscriptions are off)."""

    def _on_nmt_reset(self, cmd: int) -> None:
        """An NMT reset node / reset communication: put back what the reset resets, then boot."""
        self._boot()

    def _on_nmt_state(self, new: int) -> None:
        """An NMT start / stop / enter pre-operational to state ``new``."""
        self._nmt = new

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Join the bus: boot-up message, then PRE-OPERATIONAL (CiA 301 automatic transition)."""
        if self._started:
            return
        net = self.network
        net.add_node(self.node)
        # the node's own NMT handler replaces the LocalNode's
        net.unsubscribe(C.COB_NMT, self.node.nmt.on_command)
        self._on_join()
        for cob, cb in self._subscriptions():
            net.subscribe(cob, cb)
        if self._own_network:
            net.connect()
        self._started = True
        self._boot()
        if self.heartbeat_clock == "wall":
            self._wall_stop.clear()
            self._wall_thread = threading.Thread(target=self._wall_heartbeat, daemon=True,
                                                 name=f"sim-{self.kind}-{self.node_id}-hb")
            self._wall_thread.start()

    def stop(self) -> None:
        """Leave the bus (idempotent). A bus passed in is not shut down."""
        if not self._started:
            return
        self._started = False
        self._wall_stop.set()
        if self._wall_thread is not None:
            self._wall_thread.join(timeout=2.0)
            self._wall_thread = None
        net = self.network
        for cob, cb in self._subscriptions():
            try:
                net.unsubscribe(cob, cb)
            except (KeyError, ValueError):
                pass
        self._on_stop()
        if self._own_network and net.notifier is not None:
            net.notifier.stop(canopen.Network.NOTIFIER_SHUTDOWN_TIMEOUT)
            net.notifier = None
        # LocalNode.remove_network unsubscribes its own NMT handler, which start() replaced
        net.subscribe(C.COB_NMT, self.node.nmt.on_command)
        try:
            del net[self.node_id]
        except KeyError:
            pass

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def nmt_state(self) -> int:
        return self._nmt

    # ---------------------------------------------------------------- fault injection
    def stop_heartbeat(self) -> None:
        self._hb_stopped = True

    def resume_heartbeat(self) -> None:
        self._hb_stopped = False

    def stop_tpdo(self) -> None:
        self._tpdo_stopped = True

    def resume_tpdo(self) -> None:
        self._tpdo_stopped = False

    def _malformed_frames(self) -> dict[str, tuple[int, bytes]]:
        """The bad frames ``send_malformed`` knows, by kind (a subclass adds its TPDO's)."""
        return {"heartbeat_dlc": (C.COB_HEARTBEAT + self.node_id, b""),        # no data
                "emcy_dlc": (C.COB_EMCY + self.node_id, b"\x10\x23")}         # 2 bytes of 8

    def send_malformed(self, n: int = 1, kind: str = "tpdo_dlc") -> None:
        """Put ``n`` malformed frames of ``kind`` on the bus (``_malformed_frames``)."""
        frames = self._malformed_frames()
        if kind not in frames:
            raise ValueError(f"kind must be one of {', '.join(frames)}")
        cob, data = frames[kind]
        for _ in range(n):
            self._send(cob, data)

    # ---------------------------------------------------------------- bus
    def _send(self, cob_id: int, data: bytes) -> None:
        try:
            self.network.send_message(cob_id, data)
        except (can.CanError, RuntimeError) as e:   # bus gone at shutdown, buffer full
            self.counters["send_errors"] += 1
            log.debug("%s %d: send 0x%03X failed: %s", self.kind, self.node_id, cob_id, e)

    def _boot(self) -> None:
        with self._lock:
            self._nmt = C.NMT_BOOTUP
            self._send(C.COB_HEARTBEAT + self.node_id, bytes([C.NMT_BOOTUP]))
            self._nmt = C.NMT_PRE_OPERATIONAL

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != C.NMT_DLC:
            self.counters["malformed_rx"] += 1
            return
        cmd, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        with self._lock:
            self.counters["nmt_rx"] += 1
            if cmd in C.NMT_RESETS:
                self._on_nmt_reset(cmd)
                return
            new = C.NMT_COMMAND_STATE.get(cmd)
            if new is not None and new != self._nmt:
                self._on_nmt_state(new)

    def _heartbeat_period_s(self) -> float:
        return self._load(C.HEARTBEAT_PRODUCER) / 1000.0

    def _send_heartbeat(self) -> None:
        if self._hb_stopped:
            return
        self._send(C.COB_HEARTBEAT + self.node_id, bytes([self._nmt]))
        self.counters["heartbeat_tx"] += 1
