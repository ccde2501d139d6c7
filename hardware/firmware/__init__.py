"""The Arduino Mega 2560 firmware of the pedal and the button box, and the emulated board that runs it.

`src/` holds the C sources (avr-libc, built by `make firmware` with Debian's gcc-avr), `sim/` the simavr
harness that puts the emulated UART behind a pty. `sim.py` drives that harness from Python with the
virtual pedal's mechanics, so `STATION_PEDAL_PORT=sim` runs the station on the real firmware. See
docs/FIRMWARE.md for building, flashing a lab's boards and the wiring.
"""
