"""The moteus driver's per-period frames without moteus's asyncio cycle (issue 33, item 8).

One ``transport.cycle`` of moteus's Python library costs the 1 kHz loop ~0.7 ms of CPU
(its asyncio loop, the register encoding and the reply parsing; docs/results/
hardware-timing.md), most of a period. The armed loop's exchange is the same two frames
every period with one float changed, so :class:`TorqueFrame` has moteus's own library
build each joint's frame ONCE and rewrites only that float in place:

* the command: ``Controller.make_position(...)`` turned into the CAN message moteus's
  python-can device would send (``Transport._command_to_frame``, then
  ``PythonCanDevice._frame_to_can_message``: arbitration id ``0x8000 | source << 8 |
  id``, CAN FD with bit-rate switch, NOP-padded to an FD length); the byte offset of the
  feed-forward torque is read from the frame's own register encoding
  (:func:`write_offsets`: mjbots/moteus ``lib/python/moteus/multiplex.py``,
  ``WriteCombiner``: a WRITE subframe ``0x00 | resolution << 2 | count`` (count 0: an
  int8 count follows), the start register as a varuint, then the values in register
  order; a float32 register is ``struct.pack("<f", value)``, ``saturate`` leaving a
  float32 unscaled). The bytes equal ``make_position``'s bit for bit (tests, against
  the library);
* which received frame is whose reply: moteus's own predicate
  (``Transport._make_response_filter`` of the command), applied to the python-can message;
* the reply: :class:`ReplyDecoder`, one ``struct`` unpack of the layout the firmware
  answers the command's query with (one RESPONSE subframe ``0x20 | resolution << 2 |
  count`` per run of registers of one resolution, the layout whose size moteus
  computes as ``expected_reply_size``), each value scaled by moteus's own
  ``protocol.scale_register``; a reply of any other shape is handed to moteus's parser
  (``protocol.parse_message``), so the values always equal the library's (tests, on
  emulator replies and random ones).
"""

from __future__ import annotations

import math
import struct

F32, NOP = 3, 0x50  # multiplex.py: resolution F32, the NOP subframe (the padding)
TYPE_CODES = "bhif"  # multiplex.py TYPES: int8, int16, int32, float32 (little-endian)
COMMAND_FEEDFORWARD_TORQUE = 0x022  # registers.md
LOWEST = (-128, -32768, -(2**31), None)  # multiplex.py: an integer resolution's nan
CALL = "call"  # a register whose scaling is not a factor: moteus's scale_register is called


def _scaling(scale_register, register: int, resolution: int):
    """How moteus's ``protocol.scale_register`` maps ``register``'s raw values of
    ``resolution``, read from it on probe values: None (unchanged), a factor (the integer
    resolutions' most negative value becoming nan, as its ``_nanify`` does), or ``CALL``.
    The decoder then needs no call per value (~4 us each, 7 per reply); the result is
    checked equal to the library's on random replies in the tests."""
    lowest = LOWEST[resolution]
    probes = (1.5, -2.25, 0.0, 3e38) if resolution == F32 else (1, 2, -3, 0, -lowest - 1)
    out = [scale_register(register, resolution, p) for p in probes]
    nan_out = None if lowest is None else scale_register(register, resolution, lowest)
    if all(o == p and type(o) is type(p) for o, p in zip(out, probes)) and (
        lowest is None or nan_out == lowest
    ):
        return None
    factor = scale_register(register, resolution, probes[0])
    factor = factor / probes[0] if isinstance(factor, float) else None
    if (
        factor is not None
        and all(type(o) is float and o == p * factor for o, p in zip(out, probes))
        and (lowest is None or (isinstance(nan_out, float) and math.isnan(nan_out)))
    ):
        return factor
    return CALL


def _varuint(value: int) -> bytes:
    """multiplex.py ``WriteFrame.write_varuint``."""
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _read_varuint(data, offset: int) -> tuple[int, int]:
    result = shift = 0
    for i in range(5):
        byte = data[offset + i]
        result |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return result, offset + i + 1
    raise ValueError("invalid varuint")


def write_offsets(data) -> dict[int, tuple[int, int]]:
    """``{register: (byte offset of its value, resolution)}`` of the WRITE subframes at the
    start of a multiplex frame (moteus ``multiplex.py``: ``0x00 | resolution << 2 | count``,
    a count of 0 meaning the count follows, the start register as a varuint, then the
    values); the walk stops at the first subframe that is not a WRITE (the query)."""
    offsets: dict[int, tuple[int, int]] = {}
    i = 0
    while i < len(data) and data[i] & 0xF0 == 0x00:
        head = data[i]
        resolution, count = (head >> 2) & 0x3, head & 0x3
        i += 1
        if count == 0:
            count, i = _read_varuint(data, i)
        register, i = _read_varuint(data, i)
        size = struct.calcsize("<" + TYPE_CODES[resolution])
        for k in range(count):
            offsets[register + k] = (i, resolution)
            i += size
    return offsets


class ReplyDecoder:
    """``decoder(data)``: the register values of a reply to ``query`` (the ``[(register,
    resolution)]`` moteus's ``parse_registers`` reads from the command), as
    ``protocol.parse_message(msg).values`` gives them, or None when ``data`` is not laid
    out as the firmware answers that query (then use moteus's parser)."""

    def __init__(self, query: list[tuple[int, int]]) -> None:
        from moteus.protocol import scale_register

        self._scale = scale_register
        fmt, headers, registers = "<", [], []
        field = 0
        i = 0
        while i < len(query):
            start, resolution = query[i]
            count = 1
            while i + count < len(query) and query[i + count] == (start + count, resolution):
                count += 1
            head = bytes([0x20 | resolution << 2 | (count if count <= 3 else 0)])
            if count > 3:
                head += _varuint(count)
            head += _varuint(start)
            fmt += f"{len(head)}s"
            headers.append((field, head))
            field += 1
            for k in range(count):
                register = start + k
                factor = _scaling(scale_register, register, resolution)
                registers.append((register, resolution, field, factor, LOWEST[resolution]))
                field += 1
            fmt += TYPE_CODES[resolution] * count
            i += count
        self._struct = struct.Struct(fmt)
        self.size = self._struct.size
        self._headers = tuple(headers)
        self._registers = tuple(registers)

    def __call__(self, data) -> dict | None:
        size = self.size
        if len(data) < size:
            return None
        fields = self._struct.unpack_from(data)
        for field, head in self._headers:
            if fields[field] != head:
                return None
        if size < len(data) and data.count(NOP, size) != len(data) - size:
            return None  # more than the NOP padding follows: moteus's parser reads it
        values = {}
        for reg, res, f, factor, lowest in self._registers:
            raw = fields[f]
            if factor is None:  # moteus leaves the value as it is
                values[reg] = raw
            elif factor is CALL:
                values[reg] = self._scale(reg, res, raw)
            else:
                values[reg] = math.nan if raw == lowest else raw * factor
        return values


class TorqueFrame:
    """One joint's position-mode torque command as a python-can message, built once by
    moteus's library (``controller.make_position(**fields, feedforward_torque=0)``, the
    ``transport`` (a ``moteus.Transport``) and its python-can ``device``), of which
    :meth:`set` rewrites the feed-forward torque in place; :attr:`accepts` is moteus's
    reply filter of that command, :attr:`decode` the reply's decoder, :attr:`parse`
    moteus's own parser of a reply (``protocol.parse_message``)."""

    def __init__(self, controller, transport, device, **fields) -> None:
        from moteus.protocol import parse_registers

        command = controller.make_position(feedforward_torque=0.0, query=True, **fields)
        offset, resolution = write_offsets(command.data).get(COMMAND_FEEDFORWARD_TORQUE, (0, -1))
        if resolution != F32:
            raise ValueError(
                "the feed-forward torque is not a float32 in moteus's position command "
                f"(resolution {resolution})"
            )
        self.offset = offset
        self.message = device._frame_to_can_message(transport._command_to_frame(command))
        self.accepts = transport._make_response_filter(command)
        self.parse = command.parse
        self.decode = ReplyDecoder(parse_registers(command.data).query)
        if self.decode.size != command.expected_reply_size:
            raise ValueError(
                f"the reply layout ({self.decode.size} bytes) is not the one moteus expects "
                f"({command.expected_reply_size} bytes)"
            )
        self._pack = struct.Struct("<f").pack_into

    def set(self, feedforward: float) -> None:
        """The feed-forward torque (Nm at the board) of the next send."""
        self._pack(self.message.data, self.offset, feedforward)


_RUN_STRUCTS: dict[tuple[int, int], struct.Struct] = {}
_SCALINGS: dict[tuple[int, int], object] = {}


def parse_registers(data):
    """moteus's ``protocol.parse_registers(data)`` (the registers a frame writes, answers
    and queries, scaled), at a fraction of its cost: the emulated boards parse every
    command with it (moteus's own spends ~0.2 ms per command in ``scale_register``'s
    chain of comparisons and ``parse_frame``'s generator). WRITE, READ, RESPONSE and NOP
    subframes are walked here (``multiplex.py``'s grammar, each run of values one
    ``struct`` unpack, each register's scaling read once from ``scale_register`` by
    :func:`_scaling`); a frame with any other subframe, or one that ends inside a
    subframe, is handed to moteus's parser. Equal to moteus's on random frames (tests)."""
    from moteus.protocol import ParsedRegisters, scale_register

    command, response, query = {}, {}, []
    size, i = len(data), 0
    try:
        while i < size:
            head = data[i]
            upper = head & 0xF0
            i += 1
            if head == NOP:
                continue
            if upper not in (0x00, 0x10, 0x20):
                raise ValueError  # errors, streams, unknown: moteus's parser
            resolution, count = (head >> 2) & 0x3, head & 0x3
            if count == 0:
                count, i = _read_varuint(data, i)
                if count == 0:
                    continue
            register, i = _read_varuint(data, i)
            if upper == 0x10:
                query.extend((register + k, resolution) for k in range(count))
                continue
            run = _RUN_STRUCTS.get((count, resolution))
            if run is None:
                run = _RUN_STRUCTS[count, resolution] = struct.Struct(
                    f"<{count}{TYPE_CODES[resolution]}"
                )
            if i + run.size > size:
                raise ValueError
            target = command if upper == 0x00 else response
            for k, raw in enumerate(run.unpack_from(data, i)):
                reg = register + k
                factor = _SCALINGS.get((reg, resolution))
                if factor is None and (reg, resolution) not in _SCALINGS:
                    factor = _SCALINGS[reg, resolution] = _scaling(scale_register, reg, resolution)
                if factor is None:
                    target[reg] = raw
                elif factor is CALL:
                    target[reg] = scale_register(reg, resolution, raw)
                else:
                    target[reg] = math.nan if raw == LOWEST[resolution] else raw * factor
            i += run.size
    except (ValueError, IndexError):
        from moteus.protocol import parse_registers as library

        return library(data)
    return ParsedRegisters(command, response, query, [])
