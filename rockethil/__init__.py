"""rockethil: hardware-in-the-loop telemetry emulator for sounding rockets.

This package holds the command line (`rockethil.cli`), the configuration reader shared by the
other packages (`rockethil.config`), and the orchestration of whole runs. The physics lives in
`sim`, the virtual sensors and the MAVLink link in `emulator`, the navigation filter in `estimator`.
"""

__version__ = "0.1.0"
