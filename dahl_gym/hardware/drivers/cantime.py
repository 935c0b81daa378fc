"""Wire time of CAN frames and of one period's exchange: what a bounded wait must cover.

A CAN driver's period is an exchange: the host sends both joints' commands, both motors
answer. Its wire time is fixed by the bitrate and the frame lengths, so the bounded wait
for the replies (``reply_timeout``) is derived from it, and a configuration whose
exchange cannot fit the period is refused with the numbers (:func:`check_exchange`).

Frame lengths are worst cases (every stuff bit the rule allows):

* classical CAN (ISO 11898-1, 11-bit id): SOF, id 11, RTR, IDE, r0, DLC 4, data ``8 n``,
  CRC 15 are subject to bit stuffing (``34 + 8 n`` bits, at most ``(34 + 8 n - 1) // 4``
  stuff bits); CRC delimiter, ACK 2, EOF 7 and the 3-bit interframe space are not:
  ``8 n + 47 + (33 + 8 n) // 4`` bits, 135 for 8 bytes (Davis, Burns, Bril, Lukkien,
  "Controller Area Network (CAN) schedulability analysis: refuted, revisited and
  revised", Real-Time Systems 35, 2007, eq. 2); 29-bit ids add 20 stuffable bits.
* CAN FD (ISO 11898-1:2015, 29-bit id as moteus uses): the arbitration phase (SOF to
  BRS, 36 bits and their stuff bits) and ACK, EOF, IFS (12 bits) at the nominal
  bitrate; ESI, DLC, the data padded to an FD length, the stuff count (4), CRC 17 (up to
  16 bytes) or 21 and its fixed stuff bits, and the CRC delimiter at the data bitrate
  (with ``brs``; the nominal one without).

The firmware adds its own latency: the MIT firmware polls its CAN mailbox once per
25 us control loop (bgkatz/motorcontrol ``Core/Inc/hw_config.h:48`` ``DT .000025f``,
``Core/Src/stm32f4xx_it.c:266`` ``can_tx_rx()`` in the loop's interrupt); the host adds
the adapter's and the kernel's (USB adapters: ~0.1 ms). Those are the slack on top.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def fd_length(n: int) -> int:
    """The CAN FD frame length that holds ``n`` data bytes (the sender pads to it)."""
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise ValueError(f"a CAN FD frame holds at most 64 bytes, got {n}")


def classic_frame_bits(n: int, extended: bool = False) -> int:
    """Worst-case bits on the wire of a classical CAN data frame with ``n`` (0..8) bytes,
    interframe space included (the module docstring's formula)."""
    if not 0 <= n <= 8:
        raise ValueError(f"a classical CAN frame holds 0..8 bytes, got {n}")
    stuffable = (54 if extended else 34) + 8 * n
    return stuffable + (stuffable - 1) // 4 + 13


def fd_frame_time(n: int, nominal_bitrate: float, data_bitrate: float, brs: bool = True) -> float:
    """Worst-case wire time (s) of a CAN FD frame (29-bit id) carrying ``n`` bytes."""
    length = fd_length(n)
    arbitration = 36 + 35 // 4 + 12  # SOF..BRS with stuff bits; ACK, ACK delimiter, EOF 7, IFS 3
    crc = 17 if length <= 16 else 21
    dynamic = 1 + 4 + 8 * length  # ESI, DLC, data
    data = dynamic + dynamic // 4 + 4 + crc + math.ceil((4 + crc) / 4) + 1
    rate = data_bitrate if brs else nominal_bitrate
    return arbitration / nominal_bitrate + data / rate


def classic_frame_time(n: int, bitrate: float, extended: bool = False) -> float:
    """Worst-case wire time (s) of a classical CAN frame with ``n`` bytes at ``bitrate`` bit/s."""
    return classic_frame_bits(n, extended) / bitrate


@dataclass(frozen=True)
class ExchangeTime:
    """One period's exchange on the bus (all times in s)."""

    wire: float  # both commands and both replies back to back, worst-case stuffing
    frames: tuple[float, ...]  # each frame's wire time, in the order they travel
    description: str  # e.g. "2 x 8-byte command + 2 x 8-byte reply at 1000000 bit/s"


def mit_exchange(bitrate: float, reply_bytes: int = 8) -> ExchangeTime:
    """Two 8-byte MIT commands and two ``reply_bytes`` replies (standard ids)."""
    command, reply = classic_frame_time(8, bitrate), classic_frame_time(reply_bytes, bitrate)
    return ExchangeTime(
        2 * command + 2 * reply,
        (command, command, reply, reply),
        f"2 x 8-byte command + 2 x {reply_bytes}-byte reply at {bitrate:.0f} bit/s",
    )


def moteus_exchange(
    command_bytes: int,
    reply_bytes: int,
    nominal_bitrate: float,
    data_bitrate: float,
    fd: bool = True,
    brs: bool = True,
) -> ExchangeTime:
    """Two moteus commands of ``command_bytes`` and two replies of ``reply_bytes`` (29-bit ids)."""
    if fd:
        command = fd_frame_time(command_bytes, nominal_bitrate, data_bitrate, brs)
        reply = fd_frame_time(reply_bytes, nominal_bitrate, data_bitrate, brs)
        rates = f"{nominal_bitrate:.0f}/{data_bitrate:.0f} bit/s FD{' BRS' if brs else ''}"
    else:
        if max(command_bytes, reply_bytes) > 8:
            raise ValueError(
                f"moteus frames of {command_bytes}/{reply_bytes} bytes need CAN FD (bus.fd: true)"
            )
        command = classic_frame_time(command_bytes, nominal_bitrate, extended=True)
        reply = classic_frame_time(reply_bytes, nominal_bitrate, extended=True)
        rates = f"{nominal_bitrate:.0f} bit/s"
    return ExchangeTime(
        2 * command + 2 * reply,
        (command, command, reply, reply),
        f"2 x {fd_length(command_bytes) if fd else command_bytes}-byte command + "
        f"2 x {fd_length(reply_bytes) if fd else reply_bytes}-byte reply at {rates}",
    )


#: Time the loop keeps for itself in each period after the bounded wait (s): the
#: controller, the safety checks, the UDP reply.
LOOP_RESERVE = 0.0001


def check_exchange(
    exchange: ExchangeTime, reply_timeout: float, period: float, real_bus: bool = True
) -> None:
    """Refuse (ValueError with the numbers) a wait shorter than the exchange, or an exchange
    (or, on a real bus, a wait) that does not fit the period with ``LOOP_RESERVE`` left."""
    us = 1e6
    if exchange.wire + LOOP_RESERVE > period:
        raise ValueError(
            f"the bus cannot carry one period's exchange: {exchange.description} takes {exchange.wire * us:.0f} us "
            f"(worst-case bit stuffing), more than the {period * us:.0f} us period less {LOOP_RESERVE * us:.0f} us "
            "for the loop; raise bus.bitrate (1000000 for these motors)"
        )
    if reply_timeout < exchange.wire:
        raise ValueError(
            f"reply_timeout {reply_timeout * us:.0f} us is shorter than the exchange it waits for: {exchange.description} "
            f"takes {exchange.wire * us:.0f} us on the wire; the second reply would be late every period. "
            f"Set reply_timeout >= {exchange.wire:.6f} (omit it for the default)"
        )
    if real_bus and reply_timeout + LOOP_RESERVE > period:
        raise ValueError(
            f"reply_timeout {reply_timeout * us:.0f} us leaves less than {LOOP_RESERVE * us:.0f} us of the "
            f"{period * us:.0f} us period for the loop; set reply_timeout <= {period - LOOP_RESERVE:.6f} "
            f"(the exchange needs {exchange.wire * us:.0f} us)"
        )
