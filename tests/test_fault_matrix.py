"""The fault matrix (docs/faults.md): every fault either emulator can inject, its onset swept over the
control period, ends in SAFE within the stated number of control cycles, with zero torque on the wire
from then on.

Lockstep against the in-process emulators: the NSP wheel (``rwdither-nsp``; every ``FaultKind``, from ``start_s`` on)
and the CiA 402 drive (each injectable fault, scheduled at a drive time). "Within N cycles" counts
control cycles from the first one at or after the onset: 1 = that very cycle is already SAFE. The
wire: every NSP ``write_mode`` request the wheel received, and every RPDO1 in the raw CAN log, after
the SAFE cycle's tick carries zero torque.
"""
from __future__ import annotations

import re
from pathlib import Path

import can
import pytest
from rwdither.drivers import cia402 as C
from rwdither.fsw import config
from rwdither.fsw.interfaces import Mode
from rwdither.harness import bench
from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec

FLIGHT = config.load()
PERIOD_S = 1.0 / FLIGHT.controller.rate_hz
ONSETS = (0.0, 0.25, 0.5, 0.75)           # fractions of the control period after a control tick
DOC = Path(__file__).resolve().parents[1] / "docs" / "faults.md"

#: (bus, fault) -> stated control cycles to SAFE (the table in docs/faults.md)
STATED = {
    ("serial", "drop"): 2, ("serial", "corrupt_crc"): 2, ("serial", "nack"): 2, ("serial", "stuck"): 2,
    ("serial", "delay"): 2,
    ("can", "enter_fault"): 1, ("can", "emit_emcy"): 1, ("can", "send_malformed"): 1, ("can", "stop_tpdo"): 2,
    ("can", "stop_heartbeat"): 3, ("can", "drop_to_switched_on"): 2,
}
CAN_ACTIONS = {"enter_fault": ("enter_fault", 0x2310), "emit_emcy": ("emit_emcy", 0x4210),
               "send_malformed": ("send_malformed", 10), "stop_tpdo": ("stop_tpdo",),
               "stop_heartbeat": ("stop_heartbeat",), "drop_to_switched_on": ("drop_to_switched_on",)}


def test_every_fault_kind_is_in_the_matrix():
    assert {k for b, k in STATED if b == "serial"} == {k.value for k in FaultKind}
    assert {k for b, k in STATED if b == "can"} == set(CAN_ACTIONS)


def test_the_stated_table_is_the_documented_one():
    rows = re.findall(r"^\| (serial|can) \| `(\w+)` \|[^|]*\| (\d+) \|", DOC.read_text(), re.M)
    assert {(b, k): int(n) for b, k, n in rows} == STATED


def _wire_torques_after(rig, bus: str, t_s: float, asc: Path) -> list[float]:
    if bus == "serial":
        dev = rig.device
        out = []
        for t, pkt in dev.requests:
            if t > t_s + 1e-9 and dev.table.command_name(pkt.command) == "write_mode":
                mode, value = dev.table.unpack_mode(pkt.data)
                out.append(0.0 if mode == "idle" else value)
        return out
    # the RPDO1 of the SAFE tick itself went out before that tick's SYNC (it acts at it): the ones after
    half_tick = 0.5 / rig.drive_hz          # (the log's timestamps are rounded to the microsecond)
    return [C.decode_rpdo1(bytes(m.data))[1] for m in can.ASCReader(str(asc))
            if m.arbitration_id == C.COB_RPDO1 + 5 and not m.is_rx and m.timestamp > t_s + half_tick]


@pytest.mark.parametrize("frac", ONSETS)
@pytest.mark.parametrize("bus,kind", sorted(STATED))
def test_fault_ends_in_safe_within_the_stated_cycles_with_zero_torque(tmp_path, bus, kind, frac):
    asc = tmp_path / "bus.asc"
    # serial: this project's NSP dialect, whose telemetry counter makes a stuck wheel visible (the rw4-12
    # default has none: docs/wheels.md)
    rig = bench.EmulatedRig(FLIGHT, bus, can_log_path=str(asc) if bus == "can" else "",
                            wheel_profile="rwdither-nsp" if bus == "serial" else None)
    rig.start()
    try:
        loop = bench.BenchPhase(rig, bench._phase_config(FLIGHT, "offset_dither"))
        loop.run(1.0, lambda t, w: 0.05)
        assert loop.fsw.mode == Mode.CONTROL and loop.last_cmd.torque_nm > 0.0
        t_on = loop.t() + frac * PERIOD_S
        if bus == "serial":
            k = FaultKind(kind)
            rig.device.inject(FaultSpec(k, start_s=t_on, delay_s=1.0 if k is FaultKind.DELAY else 0.0))
        else:
            rig.drive.schedule(rig.drive.drive_t_s + frac * PERIOD_S, *CAN_ACTIONS[kind])
        n0 = len(loop.records)
        loop.run(3.0, lambda t, w: 0.05)
    finally:
        rig.close()
    after = [r for r in loop.records[n0:] if r["t_s"] >= t_on - 1e-9]
    k_safe = next(i for i, r in enumerate(after) if r["mode"] == int(Mode.SAFE))
    assert k_safe + 1 <= STATED[(bus, kind)], (k_safe + 1, rig.backend.fault)
    assert rig.backend.fault is not None
    for r in after[k_safe:]:
        assert r["mode"] == int(Mode.SAFE) and r["cmd_torque_nm_0"] == 0.0 and r["enable_0"] == 0
    t_safe = after[k_safe]["t_s"]
    wire = _wire_torques_after(rig, bus, t_safe, asc)
    assert wire and all(v == 0 for v in wire), wire[:5]
