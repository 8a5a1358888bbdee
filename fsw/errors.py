"""The project's one error root and its exit codes.

Every error the project raises on purpose derives from :class:`RwditherError` and carries the
exit code the ``rwdither`` command returns for it (``exit_code``). The families live beside the
code that raises them:

==============================================  ============================================  ============
class                                           raised for                                    exit code
==============================================  ============================================  ============
``fsw.config.ConfigError``                      an invalid configuration (names the field)    BAD_INPUT
``fsw.app.StateError``                          a flight state ``restore`` cannot take        BAD_INPUT
``fsw.telemetry.log.LogError``                  a log file that cannot be read                BAD_INPUT
``fsw.telemetry.events_log.EventLogError``      an event log that cannot be read (LogError)   BAD_INPUT
``fsw.telemetry.checkpoints.CheckpointError``   a checkpoint file that cannot be read         BAD_INPUT
``ground.logs.ReplayError``                     a log that cannot be replayed (a LogError)    BAD_INPUT
``ground.can_logs.CanLogError``                 a raw CAN log that cannot be read             BAD_INPUT
``ground.replay.ReplayInputError``              bad input to ``rwdither replay``              BAD_INPUT
``analysis.identification.IdentError``          data that cannot identify the parameters      BAD_INPUT
``analysis.calibration.CalibrationError``       a torque sensor reversed or mis-scaled        BAD_INPUT
``drivers.cia402.EdsError``                     an EDS file the drive path cannot use         BAD_INPUT
``harness.montecarlo.SchedulerError``           a Dask scheduler that cannot be used          BAD_INPUT
``tools.cliutil.UsageError``                    options that do not go together               BAD_INPUT
``tools.design.IdentifyFailed``                 ``design --from-log`` that cannot identify    BAD_INPUT
``drivers.base.DriverError``                    a device that failed or was lost              DEVICE_ERROR
``drivers.cia404_sensor.PdoError``              a CiA 404 PDO layout the driver cannot use    DEVICE_ERROR
``drivers.nrwa_t6.T6ProtocolError``             an NRWA-T6 payload not as the ICD lays it out DEVICE_ERROR
``drivers.oresat_wheel._Aborted``               an SDO the OreSat wheel aborted (internal)    DEVICE_ERROR
:class:`BenchFault`                             a bench run that ended in a fault (SAFE)      FAULT
==============================================  ============================================  ============

The concrete classes also keep their builtin base (``ValueError``, ``RuntimeError``), so an
``except ValueError`` written before the root existed still catches them.
"""
from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Exit status of every ``rwdither`` command."""

    SUCCESS = 0         # done, nothing to report
    DIFF_FOUND = 1      # a regression check found differences
    BAD_INPUT = 2       # bad input or usage (argparse's own usage errors exit 2 too)
    DEVICE_ERROR = 3    # a device failed to start or was lost (torque zeroed, drive disabled)
    FAULT = 4           # a bench run ended in a fault (the flight code in SAFE)
    HANGUP = 129        # SIGHUP (128 + 1): the terminal went away; torque zeroed, logs closed
    INTERRUPTED = 130   # Ctrl-C (128 + SIGINT)
    TERMINATED = 143    # SIGTERM (128 + 15): asked to stop; torque zeroed, logs closed


class RwditherError(Exception):
    """Root of the project's errors; ``exit_code`` is what the command line returns for it."""

    exit_code: ExitCode = ExitCode.BAD_INPUT


class BenchFault(RwditherError):
    """A bench run that ended in a fault (the flight code went to SAFE); the message says which."""

    exit_code = ExitCode.FAULT
