"""Composition of the CiA 404 torque sensor: the driver from a config section, the emulated node.

``build_cia404(section, wheel, clock, threaded)`` is the builder of sensor kind ``cia404``: it
validates the ``torque_sensor`` section (``drivers.cia404_sensor.load_params``) and makes the
driver on the wheel's bus (the wheel must be a CAN wheel; the sensor hands its COB-IDs to
``CanopenWheel.share_cob_ids``, which keeps them out of the wheel's unexpected-frame supervision).

``start_emulated_node(network, source, ...)`` puts a ``sim.cia404_sensor_device.SimCia404Sensor``
on an emulated drive's canopen network, and ``emulated_section`` is the ``torque_sensor`` section
that connects to it.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError

KIND = "cia404"
#: the emulated sensor's node id (the emulated drive is node 5)
EMULATED_NODE_ID = 6


def build_cia404(section: Mapping[str, Any], wheel: Any, clock: Clock, threaded: bool, **kw: Any) -> Any:
    """The ``Cia404TorqueSensor`` of a ``torque_sensor`` section (``kind: cia404``) on ``wheel``'s
    bus. ``ConfigError`` naming the key when the section is invalid or the wheel is not on CAN."""
    from rwdither.drivers.canopen_wheel import CanopenWheel
    from rwdither.drivers.cia404_sensor import Cia404TorqueSensor, load_params
    p = load_params(section)
    if not isinstance(wheel, CanopenWheel):
        raise ConfigError("torque_sensor.kind: cia404 needs the CAN wheel (bench.wheel_bus: can)")
    if p.node_id == wheel.params.node_id:
        raise ConfigError(f"torque_sensor.node_id: {p.node_id} is the drive's node id (can.node_id)")
    return Cia404TorqueSensor(p, wheel, clock, threaded=threaded, **kw)


def emulated_section(node_id: int = EMULATED_NODE_ID, **over: Any) -> dict[str, Any]:
    """The ``torque_sensor`` section for the emulated node."""
    return {"kind": KIND, "node_id": int(node_id), **over}


def start_emulated_node(network: Any, source: Callable[[], float], *, node_id: int = EMULATED_NODE_ID,
                        cycle_hz: float = 100.0, heartbeat_clock: str = "sync", noise_nm: float = 0.0,
                        seed: int = 7) -> Any:
    """A started ``SimCia404Sensor`` on ``network`` (the emulated drive's: start it after the drive)."""
    from rwdither.sim.cia404_sensor_device import SimCia404Sensor
    dev = SimCia404Sensor(network, node_id, source, cycle_hz=cycle_hz, heartbeat_clock=heartbeat_clock,
                          noise_nm=noise_nm, seed=seed)
    dev.start()
    return dev
