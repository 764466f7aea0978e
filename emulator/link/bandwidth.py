"""What the stream needs of a link: bytes per second per message type, against serial baud rates.

`measure` runs the emulator in-process (the same encoder, sensor suite and schedules as a live run) over
the first seconds of the flight and counts the bytes of every frame it packs (header, payload after
MAVLink 2's trailing-zero truncation, CRC, signature): exact for the configuration, the peer profile and
the signing setting given. `check_baud` compares that with what a UART carries: 8N1 framing sends 10 bits
per byte, so a line of B baud carries B / 10 bytes/s. A stream above that cannot be sent (the queue grows
without end and the peer sees data ever later): refused. Above `WARN_SHARE` of it, the line has little
room for the bursts of a tick (a GPS fix, a heartbeat) and the peer's replies: warned.

A USB flight controller (CDC ACM) ignores the baud rate and moves about 1 MB/s; give the baud rate the
device is configured with for a UART or a telemetry radio.
"""

from __future__ import annotations

from rockethil.errors import UserError

#: baud rates shown by the report
BAUDS = (57600, 115200, 230400, 460800, 921600, 1500000, 3000000)
#: share of a line's capacity above which the check warns
WARN_SHARE = 0.8
BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit


def measure(raw, *, link_config=None, peer: str = "rockethil", px4: bool = False, seed: int = 0,
            signing_key: bytes | None = None, sim_s: float = 5.0) -> dict:
    """Bytes and messages per second of simulation time, per message type, for this configuration.

    Returns {"sim_s", "peer", "signed", "messages": {type: {"hz", "bytes_per_s", "frame_bytes"}},
    "total_bytes_per_s"}."""
    from emulator.link.emulator import Emulator
    from emulator.link.transport import CallbackTransport

    emu = Emulator(raw, seed=seed, transport=CallbackTransport(lambda data: None), speed=None, lockstep=False,
                   signing_key=signing_key, px4=px4, link_config=link_config, peer=peer, hardware=False)
    t_end_us = int(round(sim_s * 1e6))
    counts = nbytes = None
    while True:  # the ticks in [0, sim_s): every periodic message counted sim_s x its rate times
        truth = emu.step()
        if truth is None or truth.t_us >= t_end_us:
            break
        counts, nbytes = dict(emu.packer.counts), dict(emu.packer.bytes)
    emu.close()
    if not counts:
        raise UserError("bandwidth: the flight is shorter than the measuring window")
    t_s = sim_s
    msgs = {k: {"hz": counts[k] / t_s, "bytes_per_s": nbytes[k] / t_s, "frame_bytes": nbytes[k] / counts[k]}
            for k in sorted(counts, key=lambda k: -nbytes[k])}
    return {"sim_s": t_s, "peer": emu.peer, "signed": signing_key is not None, "messages": msgs,
            "total_bytes_per_s": sum(nbytes.values()) / t_s}


def capacity_bytes_per_s(baud: int) -> float:
    return baud / BITS_PER_BYTE


def share(table: dict, baud: int) -> float:
    """The share of a `baud` 8N1 line the stream needs (1.0 = all of it)."""
    return table["total_bytes_per_s"] / capacity_bytes_per_s(baud)


def check_baud(table: dict, baud: int, warn=None) -> float:
    """UserError when the stream does not fit `baud`; `warn(line)` when it needs more than WARN_SHARE of it."""
    need = share(table, baud)
    fits = [b for b in BAUDS if share(table, b) <= WARN_SHARE]
    hint = f"; {fits[0]} baud or more would do" if fits else ""
    if need > 1.0:
        raise UserError(f"--target serial at {baud} baud: the stream needs {table['total_bytes_per_s']:.0f} bytes/s, "
                        f"{100 * need:.0f} % of what the line carries ({capacity_bytes_per_s(baud):.0f} bytes/s, "
                        f"8N1){hint}; or lower the sensor rates (rockethil emulate --bandwidth)")
    if need > WARN_SHARE and warn is not None:
        warn(f"emulate: warning: the stream needs {100 * need:.0f} % of a {baud} baud line "
             f"({table['total_bytes_per_s']:.0f} of {capacity_bytes_per_s(baud):.0f} bytes/s){hint}")
    return need


def format_table(table: dict, baud: int | None = None) -> str:
    bauds = sorted(set(BAUDS) | ({baud} if baud else set()))
    lines = [f"bandwidth of the stream (peer profile {table['peer']}, {'signed' if table['signed'] else 'unsigned'}, "
             f"measured over {table['sim_s']:.1f} s of the flight; 8N1 = 10 bits per byte)",
             f"  {'message':22s} {'rate Hz':>9s} {'bytes/frame':>11s} {'bytes/s':>9s}"]
    for k, m in table["messages"].items():
        lines.append(f"  {k:22s} {m['hz']:9.1f} {m['frame_bytes']:11.1f} {m['bytes_per_s']:9.0f}")
    total = table["total_bytes_per_s"]
    lines.append(f"  {'total':22s} {'':9s} {'':11s} {total:9.0f}  ({total * BITS_PER_BYTE:.0f} bit/s on a UART)")
    lines.append("  share of a serial line (8N1):")
    for b in bauds:
        sh = share(table, b)
        verdict = "does not fit" if sh > 1.0 else ("tight (warned)" if sh > WARN_SHARE else "fits")
        mark = "  <- --target" if b == baud else ""
        lines.append(f"    {b:8d} baud ({capacity_bytes_per_s(b):8.0f} bytes/s): {100 * sh:6.1f} %  {verdict}{mark}")
    return "\n".join(lines)
