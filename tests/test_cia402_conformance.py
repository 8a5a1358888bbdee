"""The emulated drive (sim.cia402_drive) driven by a client that is not this project's driver:
canopen's ``RemoteNode`` SDO client and plain PDO / NMT / SYNC frames, as a vendor tool or
another master would. Every CiA 402 state transition, and the CiA 301/402 points where the
emulator used to deviate (RPDO deadline monitoring, event-driven TPDOs, quick stop option
code, NMT resets, SDO in STOPPED, mode change while enabled, over-long RPDO, cst bit 12).
"""
from __future__ import annotations

import struct
import time
import uuid

import can
import canopen
import pytest
from canopen.sdo import SdoCommunicationError
from rwdither.drivers import cia402 as C
from rwdither.fsw import config
from rwdither.sim.cia402_drive import SimCia402Drive

canopen.Network.NOTIFIER_CYCLE = 0.01
NODE = 5
S = C.State


class Client:
    def __init__(self, heartbeat_clock: str = "sync", eds: str | None = None) -> None:
        ch = f"conf-{uuid.uuid4().hex[:10]}"
        self.drive_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        self.drive = SimCia402Drive(self.drive_bus, NODE, config.load().wheel, eds_path=eds,
                                    heartbeat_clock=heartbeat_clock)
        self.drive.start()
        self.bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        self.sniff = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        self.net = canopen.Network(self.bus)
        self.net.connect()
        self.node = canopen.RemoteNode(NODE, eds or C.default_eds_path())
        self.net.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = 0.3

    # plain frames ---------------------------------------------------------------------------
    def nmt(self, cmd: int) -> None:
        self.net.send_message(C.COB_NMT, C.encode_nmt(cmd, NODE))
        time.sleep(0.02)

    def sync(self, n: int = 1) -> None:
        for _ in range(n):
            self.net.send_message(C.COB_SYNC, b"")
            time.sleep(0.003)
        time.sleep(0.02)

    def rpdo(self, data: bytes) -> None:
        self.net.send_message(C.COB_RPDO1 + NODE, data)
        time.sleep(0.01)

    def frames(self, cob: int | None = None) -> list[can.Message]:
        out = []
        while (m := self.sniff.recv(timeout=0.0)) is not None:
            if cob is None or m.arbitration_id == cob:
                out.append(m)
        return out

    def emcy_codes(self) -> list[int]:
        return [C.decode_emcy(bytes(m.data))[0] for m in self.frames(C.COB_EMCY + NODE)]

    # SDO ------------------------------------------------------------------------------------
    def read(self, index: int, sub: int = 0) -> int:
        obj = self.node.sdo[index]
        return obj.raw if isinstance(obj, canopen.sdo.Variable) else obj[sub].raw

    def write(self, index: int, value: int, sub: int = 0) -> None:
        obj = self.node.sdo[index]
        (obj if isinstance(obj, canopen.sdo.Variable) else obj[sub]).raw = value

    def cw(self, value: int) -> S:
        self.write(C.CONTROLWORD, value)
        return self.state()

    def state(self) -> S:
        return C.decode_statusword(self.read(C.STATUSWORD))

    def close(self) -> None:
        self.net.disconnect()
        self.drive.stop()
        for b in (self.drive_bus, self.sniff):
            b.shutdown()


@pytest.fixture
def client():
    made = []

    def make(**kw) -> Client:
        c = Client(**kw)
        made.append(c)
        return c
    yield make
    for c in made:
        c.close()


def test_every_cia402_transition_over_sdo(client):
    c = client()
    assert c.state() == S.SWITCH_ON_DISABLED
    assert c.cw(C.CW_SHUTDOWN) == S.READY_TO_SWITCH_ON                   # 2
    assert c.cw(C.CW_SWITCH_ON) == S.SWITCHED_ON                         # 3
    assert c.cw(C.CW_ENABLE_OPERATION) == S.OPERATION_ENABLED            # 4
    assert c.cw(C.CW_DISABLE_OPERATION) == S.SWITCHED_ON                 # 5
    assert c.cw(C.CW_SHUTDOWN) == S.READY_TO_SWITCH_ON                   # 6
    assert c.cw(C.CW_DISABLE_VOLTAGE) == S.SWITCH_ON_DISABLED            # 7
    c.cw(C.CW_SHUTDOWN)
    assert c.cw(C.CW_QUICK_STOP) == S.SWITCH_ON_DISABLED                 # 7 (quick stop)
    c.cw(C.CW_SHUTDOWN)
    assert c.cw(C.CW_ENABLE_OPERATION) == S.OPERATION_ENABLED            # 3 + 4 in one write
    assert c.cw(C.CW_SHUTDOWN) == S.READY_TO_SWITCH_ON                   # 8
    c.cw(C.CW_ENABLE_OPERATION)
    assert c.cw(C.CW_DISABLE_VOLTAGE) == S.SWITCH_ON_DISABLED            # 9
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_SWITCH_ON)
    assert c.cw(C.CW_DISABLE_VOLTAGE) == S.SWITCH_ON_DISABLED            # 10
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_SWITCH_ON)
    assert c.cw(C.CW_QUICK_STOP) == S.SWITCH_ON_DISABLED                 # 10 (quick stop)
    # 11, 12, 16 with quick stop option 5 (stay in QUICK STOP ACTIVE)
    c.write(C.QUICK_STOP_OPTION, 5)
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_ENABLE_OPERATION)
    assert c.cw(C.CW_QUICK_STOP) == S.QUICK_STOP_ACTIVE                  # 11
    c.nmt(C.NMT_START)
    c.sync(3)
    assert c.state() == S.QUICK_STOP_ACTIVE                              # option 5: stays
    assert c.cw(C.CW_ENABLE_OPERATION) == S.OPERATION_ENABLED            # 16
    c.cw(C.CW_QUICK_STOP)
    assert c.cw(C.CW_DISABLE_VOLTAGE) == S.SWITCH_ON_DISABLED            # 12
    # 13, 14, 15: fault reaction, fault, fault reset on the rising edge of bit 7
    c.drive.enter_fault(0x2310)
    assert c.state() == S.FAULT
    assert c.cw(C.CW_FAULT_RESET) == S.SWITCH_ON_DISABLED                # 15
    assert C.EMCY_ERROR_RESET in c.emcy_codes()


@pytest.mark.parametrize("option, after", [(0, S.SWITCH_ON_DISABLED), (2, S.SWITCH_ON_DISABLED),
                                           (6, S.QUICK_STOP_ACTIVE)])
def test_quick_stop_option_code(client, option, after):
    c = client()
    c.write(C.QUICK_STOP_OPTION, option)
    c.nmt(C.NMT_START)
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_ENABLE_OPERATION)
    first = c.cw(C.CW_QUICK_STOP)
    assert first == (S.SWITCH_ON_DISABLED if option == 0 else S.QUICK_STOP_ACTIVE)
    c.sync(2)
    assert c.state() == after
    if option != 6:
        assert c.cw(C.CW_ENABLE_OPERATION) != S.OPERATION_ENABLED       # no transition 16 for 0..4


def test_mode_change_while_enabled(client):
    c = client()
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_ENABLE_OPERATION)
    c.write(C.MODES_OF_OPERATION, C.MODE_PROFILE_TORQUE)
    assert c.read(C.MODES_OF_OPERATION_DISPLAY) == C.MODE_PROFILE_TORQUE
    c.write(C.MODES_OF_OPERATION, C.MODE_CYCLIC_SYNC_TORQUE)
    assert c.read(C.MODES_OF_OPERATION_DISPLAY) == C.MODE_CYCLIC_SYNC_TORQUE
    assert c.state() == S.OPERATION_ENABLED


def test_sdo_only_client_is_not_faulted_by_the_rpdo_watchdog(client):
    c = client()
    c.nmt(C.NMT_START)
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_ENABLE_OPERATION)
    c.sync(30)                              # SYNCs, no RPDO ever: monitoring never armed
    assert c.state() == S.OPERATION_ENABLED and C.EMCY_RPDO_TIMEOUT not in c.emcy_codes()
    c.rpdo(C.encode_rpdo1(C.CW_ENABLE_OPERATION, 0))     # the first RPDO arms it
    c.sync(8)
    assert c.state() == S.FAULT and C.EMCY_RPDO_TIMEOUT in c.emcy_codes()


def test_rpdo_deadline_from_the_event_timer(client):
    c = client()
    c.write(C.RPDO1_COMM, 200, sub=5)       # 200 ms deadline
    c.nmt(C.NMT_START)
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_ENABLE_OPERATION)
    c.rpdo(C.encode_rpdo1(C.CW_ENABLE_OPERATION, 0))
    c.sync(12)                              # ~110 ms of drive time: more than 5 SYNCs, within 200 ms
    assert c.state() == S.OPERATION_ENABLED
    c.sync(15)
    assert c.state() == S.FAULT and C.EMCY_RPDO_TIMEOUT in c.emcy_codes()


def test_no_rpdo_mapped_no_watchdog(client):
    c = client()
    c.write(C.RPDO1_COMM, 0x80000000 | (C.COB_RPDO1 + NODE), sub=1)     # RPDO1 invalid
    c.nmt(C.NMT_START)
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_ENABLE_OPERATION)
    c.sync(20)
    assert c.state() == S.OPERATION_ENABLED


def test_event_driven_tpdo_with_event_timer(client):
    c = client(heartbeat_clock="wall")
    c.write(C.TPDO1_COMM, 0x80000000 | (C.COB_TPDO1 + NODE), sub=1)
    c.write(C.TPDO1_COMM, 255, sub=2)
    c.write(C.TPDO1_COMM, 50, sub=5)        # every 50 ms
    c.write(C.TPDO1_COMM, C.COB_TPDO1 + NODE, sub=1)
    c.nmt(C.NMT_START)
    c.frames()
    time.sleep(0.6)                         # no SYNC at all
    n = len(c.frames(C.COB_TPDO1 + NODE))
    assert 6 <= n <= 16
    c.write(C.TPDO1_COMM, 0, sub=5)         # change-driven only: one frame on a change
    time.sleep(0.1)
    c.frames()
    time.sleep(0.2)
    assert c.frames(C.COB_TPDO1 + NODE) == []
    c.cw(C.CW_SHUTDOWN)                     # the statusword changes
    time.sleep(0.1)
    assert len(c.frames(C.COB_TPDO1 + NODE)) == 1


def test_nmt_resets_restore_the_eds_defaults(client):
    c = client()
    default_hb = c.node.object_dictionary[C.HEARTBEAT_PRODUCER].default
    c.write(C.HEARTBEAT_PRODUCER, 250)
    c.write(C.MAX_TORQUE, 321)
    c.nmt(C.NMT_RESET_COMMUNICATION)
    assert c.read(C.HEARTBEAT_PRODUCER) == default_hb and c.read(C.MAX_TORQUE) == 321
    c.write(C.HEARTBEAT_PRODUCER, 250)
    c.cw(C.CW_SHUTDOWN)
    c.nmt(C.NMT_RESET_NODE)
    assert c.read(C.HEARTBEAT_PRODUCER) == default_hb
    assert c.read(C.MAX_TORQUE) == c.node.object_dictionary[C.MAX_TORQUE].default
    assert c.state() == S.SWITCH_ON_DISABLED


def test_no_sdo_in_stopped(client):
    c = client()
    assert c.read(C.DEVICE_TYPE) & 0xFFFF == C.DEVICE_PROFILE_CIA402
    c.nmt(C.NMT_STOP)
    with pytest.raises(SdoCommunicationError):
        c.read(C.DEVICE_TYPE)
    c.nmt(C.NMT_ENTER_PRE_OPERATIONAL)
    assert c.read(C.DEVICE_TYPE) & 0xFFFF == C.DEVICE_PROFILE_CIA402


def test_over_long_rpdo_is_applied_with_emcy_8220_and_short_one_dropped(client):
    c = client()
    c.nmt(C.NMT_START)
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_ENABLE_OPERATION)
    c.frames()
    c.rpdo(C.encode_rpdo1(C.CW_ENABLE_OPERATION, 123) + b"\x00\x00")
    c.sync(1)
    assert c.read(C.TARGET_TORQUE) == 123 and C.EMCY_PDO_LENGTH_EXCEEDED in c.emcy_codes()
    c.rpdo(struct.pack("<Hb", C.CW_ENABLE_OPERATION, 7))
    c.sync(1)
    assert c.read(C.TARGET_TORQUE) == 123 and C.EMCY_PDO_LENGTH in c.emcy_codes()


def test_cst_statusword_bit12_follows_the_interpolation_period(client):
    c = client()
    c.write(C.CYCLE_PERIOD, 10_000)
    c.write(C.MODES_OF_OPERATION, C.MODE_CYCLIC_SYNC_TORQUE)
    c.cw(C.CW_SHUTDOWN)
    c.cw(C.CW_ENABLE_OPERATION)
    c.sync(1)
    assert not c.read(C.STATUSWORD) & C.SW_FOLLOWS_COMMAND             # 60C2 = 1 ms (default), SYNC 10 ms
    c.write(C.INTERPOLATION_PERIOD, 10, sub=1)
    c.sync(1)                               # the drive's cycle updates the statusword
    assert c.read(C.STATUSWORD) & C.SW_FOLLOWS_COMMAND
    c.write(C.MODES_OF_OPERATION, C.MODE_PROFILE_TORQUE)
    c.sync(1)
    assert not c.read(C.STATUSWORD) & C.SW_FOLLOWS_COMMAND             # bit 12 means that in cst only
