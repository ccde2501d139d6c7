"""Everything that touches or imitates a device: wire protocol, pedal mechanics, serial link, virtual devices."""
