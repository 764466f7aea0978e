"""The HIL link: MAVLink 2 encoding, pacing, transports, lockstep, signing, tlog and the servo model.

Modules (only `cli` is imported by the command line at start-up; this package file imports nothing):
- `mav`: the one place pymavlink is imported (forces MAVLink 2 before the import).
- `encode`: SI readings and truth -> MAVLink messages (the only place units are converted).
- `transport`: `UdpTransport`, `TcpServerTransport` (PX4 SITL on 4560), `CallbackTransport` (in-process).
- `pacing`: absolute-deadline real-time clock with statistics.
- `lockstep`: the PX4 lockstep contract (free-run, then one HIL_SENSOR step per HIL_ACTUATOR_CONTROLS).
- `receive`: robust per-datagram parsing, signing checks, command filtering, counters.
- `signing`: key files and MAVLink 2 signing set-up.
- `servo`: controls[] -> fin deflection, limits, rate limits, first-order lag.
- `tlog`: the standard .tlog writer.
- `emulator`: the loop (sim step -> sensors -> encode -> send; receive commands).
- `config`: the `[link]` and `[servo]` tables.
"""
