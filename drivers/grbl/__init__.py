"""GRBL stage driver: a linear stage on a GRBL 1.1 controller over a serial port.

Importing this package registers it with pyserial as a URL handler package,
so ``grblsim://...`` ports (the emulated controller of
:mod:`drivers.grbl.protocol_grblsim`) open wherever a serial port does.
Entry point: ``envmatte.stages: grbl = drivers.grbl:create_stage``.
"""

import serial

# pyserial looks protocol_<scheme> modules up in these packages (see serial.serial_for_url).
if __name__ not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(__name__)

from drivers.grbl.stage import GrblAlarm, GrblError, GrblSettings, GrblStage, create_stage  # noqa: E402

__all__ = ["GrblAlarm", "GrblError", "GrblSettings", "GrblStage", "create_stage"]
