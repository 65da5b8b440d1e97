"""DYNAMIXEL Protocol 2.0 on the host: `construct` structures built from `protocol/dynamixel2.json`.

Two layers, checked against each other by the tests:

- declarative: `PACKET` (the frame) and `PARAMS[instruction]` (each instruction's parameters), built from
  the spec's parameter descriptions; `build_instruction()` / `parse_packet()` use them.
- fast paths for the cyclic traffic, plain `struct` + the `crcmod` C CRC: `encode_sync_write()`,
  `decode_packet()`, `encode_status()`, `encode_fast_status()`.

Stuffing: after each FF FF FD in the instruction..parameters region one FD is inserted (LENGTH and CRC
cover the stuffed bytes); receivers check the CRC over the raw bytes, then unstuff. Fast-read replies
(status from ID 0xFE) are never stuffed.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple

import construct as cs
import crcmod.predefined

import protocol
from protocol.framing import CrcMismatchError, StreamDecoder

SPEC = protocol.dynamixel2_spec()
HEADER = bytes(SPEC["packet"]["header"])
BROADCAST_ID: int = SPEC["packet"]["broadcast_id"]
MAX_ID: int = SPEC["packet"]["max_id"]
INST_STATUS: int = SPEC["packet"]["status_instruction"]
ALERT_BIT: int = SPEC["alert_bit"]
INSTRUCTIONS: dict[str, int] = dict(SPEC["instruction_codes"])
INSTRUCTION_NAMES: dict[int, str] = {v: k for k, v in INSTRUCTIONS.items()}
ERRORS: dict[int, str] = {v: k for k, v in SPEC["error_codes"].items()}
ITEMS: dict[str, dict[str, Any]] = SPEC["items"]

crc16 = crcmod.predefined.mkPredefinedCrcFun(SPEC["crc"]["crcmod_name"])

_PATTERN = b"\xff\xff\xfd"
_STUFFED = b"\xff\xff\xfd\xfd"
_HDR = struct.Struct("<4sBHB")


def stuff(region: bytes) -> bytes:
    """Insert FD after every FF FF FD (the run cannot overlap itself, so replace() is exact)."""
    return region.replace(_PATTERN, _STUFFED)


def unstuff(region: bytes) -> bytes:
    return region.replace(_STUFFED, _PATTERN)


# -- declarative structures ----------------------------------------------------------------------
_SCALARS = {"u8": cs.Int8ul, "u16": cs.Int16ul, "u32": cs.Int32ul}
_TUPLE_RE = re.compile(r"^\((.*)\)\[\]$")


def _field(name: str, type_text: str, outer_length: bool) -> cs.Subconstruct:
    """A construct field from the spec's parameter notation: u8/u16, bytes, u8[], (a u8, b u16...)[]."""
    if type_text in _SCALARS:
        return name / _SCALARS[type_text]
    if type_text == "bytes":
        return name / cs.GreedyBytes
    if type_text == "u8[]":
        return name / cs.GreedyRange(cs.Int8ul)
    match = _TUPLE_RE.match(type_text)
    if match:
        members = []
        for part in match.group(1).split(","):
            tokens = part.split()
            if tokens == ["data[length]"]:
                # the data length is the item's own length field, or the packet's (sync write)
                members.append("data" / cs.Bytes(cs.this._.length if outer_length else cs.this.length))
            elif len(tokens) == 2:
                members.append(_field(tokens[0], tokens[1], outer_length))
            else:
                raise ValueError(f"spec: unknown parameter notation {type_text!r}")
        return name / cs.GreedyRange(cs.Struct(*members))
    raise ValueError(f"spec: unknown parameter notation {type_text!r}")


def _params_struct(instruction: dict[str, Any]) -> cs.Construct:
    names = [p[0] for p in instruction["params"]]
    outer_length = "length" in names
    return cs.Struct(*[_field(n, t, outer_length) for n, t in instruction["params"]])


PARAMS: dict[int, cs.Construct] = {i["code"]: _params_struct(i) for i in SPEC["instructions"]}
STATUS_PARAMS = cs.Struct("error" / cs.Int8ul, "data" / cs.GreedyBytes)

PACKET = cs.Struct(
    "header" / cs.Const(HEADER),
    "id" / cs.Int8ul,
    "length" / cs.Int16ul,
    "instruction" / cs.Int8ul,
    "body" / cs.Bytes(cs.this.length - 3),
    "crc" / cs.Int16ul,
)
"""One packet as on the wire (body still stuffed)."""


def _check_id(dxl_id: int, broadcast_ok: bool = True) -> None:
    if isinstance(dxl_id, bool) or not isinstance(dxl_id, int):
        raise ValueError(f"id: expected an integer, got {type(dxl_id).__name__}")
    if not (0 <= dxl_id <= MAX_ID or (broadcast_ok and dxl_id == BROADCAST_ID)):
        raise ValueError(f"id: {dxl_id} is not 0..252" + (" or 254" if broadcast_ok else ""))


def _frame(dxl_id: int, instruction: int, body: bytes, stuffed: bool = True) -> bytes:
    region = bytes((instruction,)) + body
    if stuffed:
        region = stuff(region)
    head = _HDR.pack(HEADER, dxl_id, len(region) + 2, region[0])
    packet = head + region[1:]
    crc = crc16(packet)
    return packet + bytes((crc & 0xFF, crc >> 8))


def encode_raw(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """Any instruction with raw (unstuffed) parameters: framed, stuffed and CRC'd."""
    _check_id(dxl_id)
    if not 0 <= instruction <= 0xFF:
        raise ValueError(f"instruction: {instruction} is not 0..255")
    return _frame(dxl_id, instruction, bytes(params))


def build_instruction(instruction: str | int, dxl_id: int, **params: Any) -> bytes:
    """Build any instruction packet through its declarative structure.

    `build_instruction("WRITE", 1, address=116, data=b"\\0\\2\\0\\0")`,
    `build_instruction("SYNC_WRITE", 254, address=116, length=4, items=[{"id": 1, "data": b"..."}])`.
    """
    code = INSTRUCTIONS.get(instruction) if isinstance(instruction, str) else instruction
    if code not in PARAMS:
        raise ValueError(f"instruction: unknown {instruction!r}")
    _check_id(dxl_id)
    spec_names = {sub.name for sub in PARAMS[code].subcons}
    unknown = set(params) - spec_names
    if unknown:
        raise ValueError(f"{sorted(unknown)[0]}: unknown field for {INSTRUCTION_NAMES[code]}")
    missing = spec_names - set(params)
    if missing:
        raise ValueError(f"{sorted(missing)[0]}: missing field for {INSTRUCTION_NAMES[code]}")
    try:
        body = PARAMS[code].build(params)
    except (cs.ConstructError, TypeError, struct.error) as exc:
        field = _construct_error_field(exc, spec_names)
        raise ValueError(f"{field}: {exc}") from exc
    return _frame(dxl_id, code, body)


def _construct_error_field(exc: Exception, names: Iterable[str]) -> str:
    path = getattr(exc, "path", "") or str(exc)
    for name in names:
        if name in path:
            return name
    return "params"


class Packet(NamedTuple):
    """A received packet, unstuffed: `error` is None for instructions; `params` excludes the error byte."""

    id: int
    instruction: int
    error: int | None
    params: bytes

    @property
    def is_status(self) -> bool:
        return self.instruction == INST_STATUS

    @property
    def error_number(self) -> int:
        return (self.error or 0) & 0x7F

    @property
    def alert(self) -> bool:
        return bool((self.error or 0) & ALERT_BIT)

    @property
    def error_name(self) -> str:
        return "OK" if not self.error_number else ERRORS.get(self.error_number, f"ERROR_{self.error_number}")

    @property
    def instruction_name(self) -> str:
        return "STATUS" if self.is_status else INSTRUCTION_NAMES.get(self.instruction, f"0x{self.instruction:02X}")

    def fields(self) -> cs.Container:
        """The parameters through the instruction's declarative structure."""
        if self.is_status:
            return cs.Container(error=self.error, data=self.params)
        if self.instruction not in PARAMS:
            raise ValueError(f"instruction: unknown 0x{self.instruction:02X}")
        return PARAMS[self.instruction].parse(self.params)


class CrcError(CrcMismatchError):
    """A packet whose CRC does not match."""


def decode_packet(raw: bytes | bytearray | memoryview) -> Packet:
    """One complete packet (header..CRC) to a Packet; ValueError (CrcError for the CRC) if invalid."""
    raw = bytes(raw)
    if len(raw) < 10 or raw[:4] != HEADER:
        raise ValueError("packet: no header, or shorter than 10 bytes")
    if len(raw) != 7 + (raw[5] | (raw[6] << 8)):
        raise ValueError(f"packet: LENGTH says {7 + (raw[5] | (raw[6] << 8))} bytes, got {len(raw)}")
    return _checked_packet(raw, 0, len(raw))


_new_packet = tuple.__new__  # Packet(...) is a Python-level __new__ around this (namedtuple's _make calls it too)


def _checked_packet(buf: bytes | bytearray, i: int, end: int) -> Packet:
    """The frame buf[i:end], of the right length: check its CRC, unstuff, split (the stream decoder's hot path).
    Read where it lies: only the parameters are copied out, and unstuffed only if they hold a stuffed FF FF FD."""
    if crc16(buf[i : end - 2]) != buf[end - 2] | (buf[end - 1] << 8):
        raise CrcError("packet: bad CRC")
    dxl_id = buf[i + 4]
    if buf[i + 7] == INST_STATUS:
        if end - i < 11:
            raise ValueError("packet: status without error byte")
        if dxl_id == BROADCAST_ID or buf.find(_STUFFED, i + 7, end - 2) < 0:  # (a fast read's reply is not stuffed)
            params = bytes(buf[i + 9 : end - 2])
        else:
            params = bytes(buf[i + 7 : end - 2]).replace(_STUFFED, _PATTERN)[2:]
        return _new_packet(Packet, (dxl_id, INST_STATUS, buf[i + 8], params))
    return _new_packet(Packet, (dxl_id, buf[i + 7], None, bytes(buf[i + 7 : end - 2]).replace(_STUFFED, _PATTERN)[1:]))


def parse_packet(raw: bytes | bytearray | memoryview) -> Packet:
    """decode_packet() through the declarative PACKET structure (slower; used to cross-check)."""
    try:
        c = PACKET.parse(bytes(raw))
    except cs.ConstructError as exc:
        raise ValueError(f"packet: {exc}") from exc
    if len(raw) != 7 + c.length:
        raise ValueError("packet: trailing bytes")
    if crc16(bytes(raw)[:-2]) != c.crc:
        raise CrcError("packet: bad CRC")
    region = bytes((c.instruction,)) + c.body
    if not (c.instruction == INST_STATUS and c.id == BROADCAST_ID):
        region = unstuff(region)
    if c.instruction == INST_STATUS:
        if len(region) < 2:
            raise ValueError("packet: status without error byte")
        status = STATUS_PARAMS.parse(region[1:])
        return Packet(c.id, c.instruction, status.error, status.data)
    return Packet(c.id, c.instruction, None, region[1:])


# -- fast paths ----------------------------------------------------------------------------------
_SIZES = {1: "B", 2: "H", 4: "I"}
INST_SYNC_WRITE: int = INSTRUCTIONS["SYNC_WRITE"]
_SYNC_WRITE_HEAD = HEADER + bytes((BROADCAST_ID,))


def _item_bytes(value: int, size: int, name: str) -> bytes:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name}: expected an integer, got {type(value).__name__}")
    if size not in _SIZES:
        raise ValueError(f"{name}: size must be 1, 2 or 4")
    if not -(1 << (8 * size - 1)) <= value < (1 << (8 * size)):
        raise ValueError(f"{name}: {value} does not fit in {size} bytes")
    return (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


_SYNC_WRITE_STRUCTS: dict[tuple[int, int], struct.Struct] = {}


def encode_sync_write(address: int, size: int, values: Mapping[int, int]) -> bytes:
    """SYNC_WRITE of one integer item (`size` bytes, signed or unsigned) to each {id: value}."""
    if isinstance(address, bool) or not isinstance(address, int) or not 0 <= address <= 0xFFFF:
        raise ValueError(f"address: {address!r} is not 0..65535")
    key = (len(values), size)
    layout = _SYNC_WRITE_STRUCTS.get(key)
    if layout is None:
        if size not in _SIZES:
            raise ValueError(f"size: {size!r} is not 1, 2 or 4")
        if not values:
            raise ValueError("values: at least one {id: value}")
        layout = _SYNC_WRITE_STRUCTS[key] = struct.Struct("<BHH" + ("B" + _SIZES[size]) * len(values))
    bits = 8 * size
    lo, hi, mask = -(1 << (bits - 1)), (1 << bits) - 1, (1 << bits) - 1
    args: list[int] = []
    for dxl_id, value in values.items():
        if type(dxl_id) is not int or not 0 <= dxl_id <= MAX_ID:
            raise ValueError(f"id: {dxl_id!r} is not 0..252")
        if type(value) is not int or not lo <= value <= hi:
            raise ValueError(f"values[{dxl_id}]: {value!r} does not fit in {size} bytes")
        args.append(dxl_id)
        args.append(value & mask)
    region = layout.pack(INST_SYNC_WRITE, address, size, *args)
    if _PATTERN in region:
        region = region.replace(_PATTERN, _STUFFED)
    packet = _SYNC_WRITE_HEAD + struct.pack("<H", len(region) + 2) + region
    crc = crc16(packet)
    return packet + bytes((crc & 0xFF, crc >> 8))


def encode_write(dxl_id: int, address: int, value: int, size: int) -> bytes:
    _check_id(dxl_id)
    return _frame(dxl_id, INSTRUCTIONS["WRITE"], struct.pack("<H", address) + _item_bytes(value, size, "value"))


def encode_read(dxl_id: int, address: int, length: int) -> bytes:
    _check_id(dxl_id, broadcast_ok=False)
    return _frame(dxl_id, INSTRUCTIONS["READ"], struct.pack("<HH", address, length))


def encode_ping(dxl_id: int) -> bytes:
    _check_id(dxl_id)
    return _frame(dxl_id, INSTRUCTIONS["PING"], b"")


def encode_sync_read(address: int, length: int, ids: Sequence[int], fast: bool = False) -> bytes:
    for dxl_id in ids:
        _check_id(dxl_id, broadcast_ok=False)
    name = "FAST_SYNC_READ" if fast else "SYNC_READ"
    return _frame(BROADCAST_ID, INSTRUCTIONS[name], struct.pack("<HH", address, length) + bytes(ids))


def encode_status(dxl_id: int, error: int, data: bytes = b"") -> bytes:
    """A status packet as a servo sends it (stuffed)."""
    _check_id(dxl_id, broadcast_ok=False)
    if not 0 <= error <= 0xFF:
        raise ValueError(f"error: {error} is not 0..255")
    return _frame(dxl_id, INST_STATUS, bytes((error,)) + bytes(data))


def encode_fast_status(blocks: Sequence[tuple[int, int, bytes]]) -> bytes:
    """A Fast Sync/Bulk Read reply: blocks of (error, id, data), each followed by the running CRC of
    the packet so far; ID 0xFE, never stuffed."""
    if not blocks:
        raise ValueError("blocks: at least one block")
    length = 1 + sum(4 + len(data) for _, _, data in blocks)  # 0x55 + blocks; the last CRC is the packet CRC
    packet = bytearray(_HDR.pack(HEADER, BROADCAST_ID, length, INST_STATUS))
    for error, dxl_id, data in blocks:
        _check_id(dxl_id, broadcast_ok=False)
        packet += bytes((error, dxl_id)) + bytes(data)
        crc = crc16(bytes(packet))
        packet += bytes((crc & 0xFF, crc >> 8))
    return bytes(packet)


def split_fast_status(packet: Packet, data_lens: Sequence[int]) -> list[tuple[int, int, bytes]]:
    """The (error, id, data) blocks of a fast-read reply whose blocks carry data_lens[k] bytes."""
    if not packet.is_status or packet.id != BROADCAST_ID:
        raise ValueError("packet: not a fast-read reply (status from ID 0xFE)")
    body = bytes((packet.error or 0,)) + packet.params
    expected = sum(4 + n for n in data_lens) - 2
    if len(body) != expected:
        raise ValueError(f"packet: {len(body)} bytes of blocks, expected {expected}")
    blocks = []
    off = 0
    for n in data_lens:
        blocks.append((body[off], body[off + 1], body[off + 2 : off + 2 + n]))
        off += n + 4
    return blocks


# -- streams ---------------------------------------------------------------------------------------
class Dxl2Framer:
    """Protocol 2.0 framing for StreamDecoder: header FF FF FD 00, LENGTH, CRC over the raw bytes."""

    sync = HEADER
    header_len = 7

    def __init__(self, max_frame_len: int = 1024):
        self.max_frame_len = max_frame_len

    def frame_length(self, buf: bytearray, i: int) -> int:
        dxl_id = buf[i + 4]
        if dxl_id > MAX_ID and dxl_id != BROADCAST_ID:
            return -1
        length = buf[i + 5] | (buf[i + 6] << 8)
        if length < 3 or 7 + length > self.max_frame_len:
            return -1
        return 7 + length

    def check_and_decode(self, buf: bytearray, i: int, n: int) -> Packet:
        return _checked_packet(buf, i, i + n)  # a Packet keeps its params: bytes of its own


def stream_decoder(max_frame_len: int = 1024) -> StreamDecoder[Packet]:
    """A streaming Protocol 2.0 decoder: `feed(bytes) -> [Packet]`, counters in `.counters`."""
    return StreamDecoder(Dxl2Framer(max_frame_len))
