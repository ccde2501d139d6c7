"""Virtual devices: the pedal and the six-button box as separate OS processes behind a real pty.

They speak SPEC §5 exactly like the Arduino Mega behind /dev/ttyACM0, so the station cannot tell them
from the hardware. `python -m hardware.virtual pedal|buttons --help` for the command line; the station
starts them through `VirtualDevice` (launcher.py) and drives them over a local control socket.
"""
