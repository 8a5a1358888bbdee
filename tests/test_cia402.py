"""drivers/cia402: state decoding, controlword sequences, per-mille and velocity scaling, EMCY
names, and the EDS loading on both sides (LocalNode, RemoteNode)."""
from __future__ import annotations

import math

import canopen
import pytest
from rwdither.drivers import cia402 as C
from rwdither.sim.cia402_drive import default_eds_path

S = C.State


@pytest.mark.parametrize("sw,state", [
    (0x0000, S.NOT_READY_TO_SWITCH_ON), (0x0040, S.SWITCH_ON_DISABLED), (0x0250, S.SWITCH_ON_DISABLED),
    (0x0021, S.READY_TO_SWITCH_ON), (0x0031, S.READY_TO_SWITCH_ON), (0x0023, S.SWITCHED_ON),
    (0x0233, S.SWITCHED_ON), (0x0027, S.OPERATION_ENABLED), (0x0637, S.OPERATION_ENABLED),
    (0x0007, S.QUICK_STOP_ACTIVE), (0x0017, S.QUICK_STOP_ACTIVE), (0x000F, S.FAULT_REACTION_ACTIVE),
    (0x001F, S.FAULT_REACTION_ACTIVE), (0x0008, S.FAULT), (0x0218, S.FAULT), (0x0088, S.FAULT),
])
def test_statusword_decoding(sw, state):
    assert C.decode_statusword(sw) == state


def test_statusword_of_each_state_decodes_back():
    for state, sw in C.STATE_STATUSWORD.items():
        assert C.decode_statusword(sw | C.SW_REMOTE | C.SW_TARGET_REACHED) == state


def test_every_statusword_decodes_to_one_state():
    for sw in range(0, 0x10000, 7):
        assert isinstance(C.decode_statusword(sw), S)


def _walk(start: S, max_steps: int = 8) -> tuple[S, list[int]]:
    """Master sequence against the drive-side state machine."""
    state, prev, cws = start, 0, []
    for _ in range(max_steps):
        if state == S.OPERATION_ENABLED:
            break
        cw = C.controlword_toward_enabled(state, prev)
        assert cw is not None
        cws.append(cw)
        state = C.next_state(state, prev, cw)
        prev = cw
    return state, cws


@pytest.mark.parametrize("start,expected", [
    (S.SWITCH_ON_DISABLED, [0x06, 0x07, 0x0F]),
    (S.READY_TO_SWITCH_ON, [0x07, 0x0F]),
    (S.SWITCHED_ON, [0x0F]),
    (S.OPERATION_ENABLED, []),
    (S.QUICK_STOP_ACTIVE, [0x00, 0x06, 0x07, 0x0F]),
    (S.FAULT, [0x80, 0x06, 0x07, 0x0F]),
])
def test_sequence_to_operation_enabled_from_each_state(start, expected):
    final, cws = _walk(start)
    assert final == S.OPERATION_ENABLED
    assert cws == expected


def test_fault_reset_needs_rising_edge_of_bit7():
    # bit 7 already high: the step is 0x0000 first, then 0x0080 (the edge)
    assert C.controlword_toward_enabled(S.FAULT, 0x0080) == 0x0000
    assert C.controlword_toward_enabled(S.FAULT, 0x0000) == 0x0080
    assert C.next_state(S.FAULT, 0x0080, 0x0080) == S.FAULT          # no edge: stays
    assert C.next_state(S.FAULT, 0x0000, 0x0080) == S.SWITCH_ON_DISABLED
    assert C.next_state(S.FAULT, 0x0000, 0x000F) == S.FAULT          # enable does not clear a fault


def test_states_that_end_by_themselves_are_left_alone():
    assert C.controlword_toward_enabled(S.NOT_READY_TO_SWITCH_ON, 0) is None
    assert C.controlword_toward_enabled(S.FAULT_REACTION_ACTIVE, 0) is None


@pytest.mark.parametrize("state,cw,new", [
    (S.OPERATION_ENABLED, 0x07, S.SWITCHED_ON),          # disable operation
    (S.OPERATION_ENABLED, 0x06, S.READY_TO_SWITCH_ON),   # shutdown
    (S.OPERATION_ENABLED, 0x00, S.SWITCH_ON_DISABLED),   # disable voltage
    (S.OPERATION_ENABLED, 0x02, S.QUICK_STOP_ACTIVE),    # quick stop
    (S.READY_TO_SWITCH_ON, 0x0F, S.OPERATION_ENABLED),   # 3 + 4
    (S.SWITCH_ON_DISABLED, 0x0F, S.SWITCH_ON_DISABLED),  # no shortcut from here
    (S.SWITCHED_ON, 0x02, S.SWITCH_ON_DISABLED),
    (S.QUICK_STOP_ACTIVE, 0x0F, S.OPERATION_ENABLED),
])
def test_drive_transitions(state, cw, new):
    assert C.next_state(state, 0x0F, cw) == new


def test_permille_scaling_rounds_half_away_and_saturates():
    r = 0.5
    assert C.torque_nm_to_permille(0.0, r) == 0
    assert C.torque_nm_to_permille(0.25, r) == 500
    assert C.torque_nm_to_permille(-0.25, r) == -500
    assert C.torque_nm_to_permille(0.00025, r) == 1          # exactly 0.5 per mille -> away from 0
    assert C.torque_nm_to_permille(-0.00025, r) == -1
    assert C.torque_nm_to_permille(0.000249, r) == 0
    assert C.torque_nm_to_permille(1e6, r) == 32767
    assert C.torque_nm_to_permille(-1e6, r) == -32768
    for t in (0.0123, -0.4567, 0.014):
        pm = C.torque_nm_to_permille(t, r)
        assert abs(C.permille_to_torque_nm(pm, r) - t) <= r / 2000.0 + 1e-15
    with pytest.raises(ValueError):
        C.torque_nm_to_permille(math.nan, r)
    with pytest.raises(ValueError):
        C.torque_nm_to_permille(0.1, 0.0)


def test_max_permille_never_exceeds_limit():
    for limit, rated in ((0.1234, 0.5), (0.5, 0.5), (0.014, 0.043), (0.3, 0.7), (1e-3, 0.5)):
        m = C.max_permille_within(limit, rated)
        assert C.permille_to_torque_nm(m, rated) <= limit + 1e-15
        assert C.permille_to_torque_nm(m + 1, rated) > limit
    assert C.max_permille_within(0.5, 0.5) == 1000


@pytest.mark.parametrize("unit,scale,rate,raw", [
    ("rpm", 1.0, 2 * math.pi, 60), ("rpm", 100.0, -2 * math.pi, -6000),
    ("rad_s", 1000.0, 1.5, 1500), ("counts", 4096.0, 2 * math.pi, 4096),
])
def test_velocity_units(unit, scale, rate, raw):
    assert C.encode_velocity(rate, unit, scale) == raw
    assert C.decode_velocity(raw, unit, scale) == pytest.approx(rate, rel=1e-12)


def test_velocity_saturates_int32_and_rejects_bad_unit():
    assert C.encode_velocity(1e12, "rpm", 100.0) == C.INT32_MAX
    with pytest.raises(ValueError):
        C.encode_velocity(1.0, "deg_s", 1.0)


def test_emcy_names():
    assert C.emcy_name(0x2310) == "continuous over-current"
    assert C.emcy_name(0x8130) == "life guard or heartbeat error"
    assert C.emcy_name(0x2399) == "current"           # class fallback
    assert C.emcy_name(0x4321) == "temperature"
    assert C.fault_reason_for_emcy(0x2310) == "emcy:0x2310"


def test_eds_loads_as_local_and_remote_node():
    path = default_eds_path()
    local = canopen.LocalNode(5, path)
    remote = canopen.RemoteNode(5, path)
    for node in (local, remote):
        od = node.object_dictionary
        for idx in (0x1000, 0x1001, 0x1006, 0x1014, 0x1016, 0x1017, 0x1400, 0x1600, 0x1800, 0x1A00,
                    C.CONTROLWORD, C.STATUSWORD, C.MODES_OF_OPERATION, C.MODES_OF_OPERATION_DISPLAY,
                    C.TARGET_TORQUE, C.RATED_TORQUE, C.VELOCITY_ACTUAL, C.TORQUE_ACTUAL):
            assert idx in od, hex(idx)
        assert od[0x1014].default == 0x85                 # $NODEID+0x80
        assert od[0x1800][1].default == 0x185
        assert od[0x1000].default & 0xFFFF == 402
        assert len(node.rpdo.map) == 1 and len(node.tpdo.map) == 1
    # default TPDO1 map is the one the driver configures
    for idx, mapping in ((0x1A00, C.TPDO1_MAPPING), (0x1600, C.RPDO1_MAPPING)):
        od = local.object_dictionary[idx]
        n = od[0].default
        got = [((od[i].default >> 16), (od[i].default >> 8) & 0xFF, od[i].default & 0xFF)
               for i in range(1, n + 1)]
        assert got == [tuple(m) for m in mapping]


# --------------------------------------------------------------------------------------------
# Frames (the one layout table of the driver, the decoder and the simulated drive)
# --------------------------------------------------------------------------------------------
def test_golden_pdo_frames():
    assert C.encode_rpdo1(C.CW_ENABLE_OPERATION, -28) == bytes.fromhex("0f00e4ff")
    assert C.decode_rpdo1(bytes.fromhex("0600 0000")) == (C.CW_SHUTDOWN, 0)
    assert C.decode_tpdo1(bytes.fromhex("3700 e8030000 1400")) == (0x0037, 1000, 20)
    assert C.encode_tpdo1(0x0008, -1000, -20) == bytes.fromhex("0800 18fcffff ecff")


def test_golden_emcy_heartbeat_nmt_frames():
    assert C.encode_emcy(0x2310, C.ERR_REG_GENERIC, b"\xaa" * 7) == bytes.fromhex("1023 01 aaaaaaaaaa")
    assert C.encode_emcy(C.EMCY_ERROR_RESET, 0) == bytes(8)
    assert C.decode_emcy(bytes.fromhex("5082 11 0000000000")) == (C.EMCY_RPDO_TIMEOUT, 0x11, bytes(5))
    assert C.decode_heartbeat(b"\x85") == C.NMT_OPERATIONAL and C.decode_heartbeat(b"\x7f") == C.NMT_PRE_OPERATIONAL
    assert C.encode_nmt(C.NMT_ENTER_PRE_OPERATIONAL, 5) == b"\x80\x05" and C.encode_nmt(C.NMT_START, 0) == b"\x01\x00"


@pytest.mark.parametrize("decode,n", [(C.decode_rpdo1, 4), (C.decode_tpdo1, 8), (C.decode_emcy, 8),
                                      (C.decode_heartbeat, 1)])
def test_frame_decoders_refuse_other_lengths(decode, n):
    decode(bytes(n))
    for k in (0, n - 1, n + 1):
        with pytest.raises(ValueError, match=f"{n} data bytes, got {k}"):
            decode(bytes(k))


def test_heartbeat_consumer_entry_round_trip():
    assert C.heartbeat_consumer_entry(1, 0.35) == (1 << 16) | 350
    assert C.decode_heartbeat_consumer_entry(C.heartbeat_consumer_entry(7, 1.25)) == (7, 1.25)
    assert C.heartbeat_consumer_entry(1, 100.0) & 0xFFFF == 0xFFFF          # saturated at 65.535 s


def test_nmt_and_emcy_tables():
    assert set(C.NMT_COMMAND_STATE.values()) <= set(C.NMT_STATE_NAMES)
    assert not set(C.NMT_RESETS) & set(C.NMT_COMMAND_STATE)
    for code in (C.EMCY_ERROR_RESET, C.EMCY_GENERIC, C.EMCY_HEARTBEAT, C.EMCY_PDO_LENGTH, C.EMCY_RPDO_TIMEOUT):
        assert code in C.EMCY_NAMES
    assert C.is_error_reset(0x0000) and C.is_error_reset(0x00FF) and not C.is_error_reset(C.EMCY_GENERIC)
