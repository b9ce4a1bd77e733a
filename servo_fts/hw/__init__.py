"""Hardware side of the driver: the DAQ-bridge wire protocol, the `serial` backend, a bridge
emulator on a pseudo-terminal, and calibration from a step response. See docs/serial.md."""
