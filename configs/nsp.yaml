# NSP (NanoSatellite Protocol) reaction wheel table: every number the serial wheel backend and the
# wheel emulator put on the wire comes from here, so a wheel variant is a change to this file.
# Loaded and validated by drivers.nsp.NspTable (yaml.safe_load; unknown or missing keys stop loading).
#
# Packet: [destination][source][control][data...][crc_lo][crc_hi], SLIP framed (END 0xC0 at both ends),
# control = poll (0x80) | B/ACK (0x40) | 5-bit command (0x1F); CRC-16/MCRF4XX over dest..data;
# multi-byte values little-endian. See docs/serial_wheel.md.

addresses:
  host: 0x11                 # the flight computer / bench host
  wheel: 0x20                # default wheel address (SerialWheelParams.address overrides per wheel)

commands:                    # 5-bit command codes (0..31)
  ping: 0x00                 # reply data: ASCII device identification
  init: 0x01                 # start the application (a wheel boots into its loader; app commands NACK before INIT)
  peek: 0x02                 # reserved (memory read), not used by the backend
  poke: 0x03                 # reserved (memory write), not used by the backend
  read_telemetry: 0x07       # reply data: the telemetry block below
  write_mode: 0x08           # request data: mode code (u8) + setpoint (setpoint.type); reply: empty ACK
  clear_errors: 0x09         # clear the latched error word
  read_errors: 0x0C          # reply data: error word (u32)

modes:                       # mode codes carried by write_mode and reported in telemetry
  idle: 0                    # motor off, wheel coasts
  speed: 2                   # closed speed loop in the wheel electronics, setpoint in rad/s (scaled)
  torque: 4                  # open torque (current) loop, setpoint in N-m (scaled)

setpoint:
  type: i32                  # signed 32-bit little-endian; values saturate at the type's range
  torque_nm_per_lsb: 1.0e-6              # 1 uN-m per LSB
  speed_rad_s_per_lsb: 0.0010471975511965976   # 0.01 rpm per LSB

telemetry:                   # the read_telemetry block, fields in wire order (little-endian)
  fields:
    - {name: mode, type: u8, si_per_lsb: 1.0, unit: "code"}          # current mode code
    - {name: errors, type: u8, si_per_lsb: 1.0, unit: "flags"}       # low byte of the latched error word
    - {name: speed, type: i32, si_per_lsb: 0.0010471975511965976, unit: "rad/s"}   # 0.01 rpm per LSB
    - {name: current, type: i16, si_per_lsb: 0.001, unit: "A"}       # motor current, 1 mA per LSB
    - {name: count, type: u16, si_per_lsb: 1.0, unit: "samples"}     # +1 per fresh sample (wraps)
  # Motor torque constant used to report drive torque from the current field (N-m per A);
  # 0 means the current is not mapped to torque and read_drive_torque() returns None.
  torque_per_amp_nm_a: 0.05

errors:                      # bit numbers in the 32-bit error word
  overspeed: 0
  overcurrent: 1
  watchdog: 2                # no accepted write_mode for the wheel's command timeout -> idle
  comm: 3                    # a request with a bad CRC or malformed frame was received
