"""The emulator: virtual sensors (`emulator.sensors`) and the MAVLink HIL link (`emulator.link`).

Nothing is imported here, so `rockethil` subcommands that do not need the emulator stay fast.
"""
