"""Virtual sensors: one module per sensor (imu, magnetometer, barometer, gps), datasheet presets, the
suite that samples them on the simulation tick grid, the [sensors] configuration and `rockethil sensors`.
See emulator/sensors/README.md. Only the standard library is imported here.
"""
