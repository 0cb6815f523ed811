"""wheelleg HAL: the CAN protocol (one DBC file), its codecs, the device drivers and bus access
(python-can only; `hal.lockstep_bus` is the in-process `lockstep` python-can interface).

Imports none of `firmware`, `plant`, `tools`. It is the lowest layer: the firmware uses its drivers,
the plant's simulated devices use its codecs, and both read their TOML through `hal.config`.
"""
