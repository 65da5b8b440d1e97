"""fishlink on the host: one `construct` structure per message, built from `protocol/fishlink.json`.

    frame = encode("COMMAND", seq=3, token=7, command="SWIM", freq_mhz=1000)   # from the host
    stream = LinkStream(sender="HOST")                                         # what the fish hears
    for msg in stream.feed(frame):
        msg.name, msg.seq, msg.freq_mhz, msg.sender

Frame: A5 5A LEN FLAGS SEQ MSGID PAYLOAD CRC_L CRC_H. FLAGS bit 0 (FROM_FISH) says which side sent it. The
CRC-16/BUYPASS (crcmod) covers LEN..PAYLOAD and then the message's CRC_EXTRA byte, which is not sent: a peer
built from a different message definition fails the CRC. Enum fields take and give names (`mode="HEADING"`)
as well as numbers.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import construct as cs
import crcmod.predefined

import protocol
from protocol.framing import CrcMismatchError, DecoderCounters, StreamDecoder

SPEC = protocol.fishlink_spec()
SYNC = bytes(SPEC["framing"]["sync"])
OVERHEAD: int = SPEC["framing"]["overhead"]
HEADER_LEN: int = SPEC["framing"]["header_len"]
SPEC_HASH: int = SPEC["spec_hash"]
VERSION: tuple[int, int] = tuple(SPEC["version"])  # type: ignore[assignment]
ENUMS: dict[str, dict[str, int]] = SPEC["enums"]
MESSAGES: dict[str, dict[str, Any]] = SPEC["by_name"]
MESSAGES_BY_ID: dict[int, dict[str, Any]] = SPEC["by_id"]
for _m in SPEC["messages"]:
    _m["crc_extra_byte"] = bytes((_m["crc_extra"],))

crc16 = crcmod.predefined.mkPredefinedCrcFun(SPEC["framing"]["crc"]["crcmod_name"])

_TYPES = {"u8": cs.Int8ul, "i8": cs.Int8sl, "u16": cs.Int16ul, "i16": cs.Int16sl, "u32": cs.Int32ul, "i32": cs.Int32sl}


class CharField(cs.Adapter):
    """char[N]: ASCII text NUL-padded to N bytes; on parse, the text ends at the first NUL (as in C and in
    the firmware's get_text)."""

    def __init__(self, size: int):
        super().__init__(cs.Bytes(size))
        self.size = size

    def _decode(self, obj: bytes, context: Any, path: str) -> str:
        return obj.split(b"\0", 1)[0].decode("ascii")

    def _encode(self, obj: str, context: Any, path: str) -> bytes:
        return obj.encode("ascii").ljust(self.size, b"\0")


def _payload_struct(message: dict[str, Any]) -> cs.Construct:
    subcons = []
    for f in message["field_list"]:
        if f["base"] == "char":
            subcons.append(f["name"] / CharField(f["size"]))
        else:
            subcons.append(f["name"] / _TYPES[f["base"]])
    return cs.Struct(*subcons)


PAYLOADS: dict[str, cs.Construct] = {name: _payload_struct(m) for name, m in MESSAGES.items()}
"""The declarative payload structure of each message."""


class _Unpacker:
    """The payload structure flattened to one `struct` format (the same layout as PAYLOADS[name]; the
    tests check they agree), for the hot path: construct's own parser costs ~13 us per TELEMETRY."""

    def __init__(self, message: dict[str, Any]):
        self.struct = struct.Struct(message["struct_format"])
        self.names = tuple(f["name"] for f in message["field_list"])
        self.chars = tuple(k for k, f in enumerate(message["field_list"]) if f["base"] == "char")

    def unpack(self, payload: bytes) -> dict[str, Any]:
        values = self.struct.unpack(payload)
        if self.chars:
            values = list(values)
            for k in self.chars:
                values[k] = values[k].split(b"\0", 1)[0].decode("ascii")
        return dict(zip(self.names, values, strict=True))


_UNPACKERS = {name: _Unpacker(m) for name, m in MESSAGES.items()}

FROM_FISH: int = ENUMS["FRAME_FLAG"]["FROM_FISH"]
SENDERS = ("HOST", "FISH")  # by the FROM_FISH bit

FRAME = cs.Struct(
    "sync" / cs.Const(SYNC),
    "length" / cs.Int8ul,
    "flags" / cs.Int8ul,
    "seq" / cs.Int8ul,
    "msg_id" / cs.Int8ul,
    "payload" / cs.Bytes(cs.this.length),
    "crc" / cs.Int16ul,
)
"""One frame as on the wire."""


class Message:
    """A decoded message: its name, its fields (char fields as str), the frame's sequence number and who sent
    it ("HOST" or "FISH", from FLAGS). Fields read as attributes too (`msg.freq_mhz`), except a field called
    like the message's own `name`, `fields`, `seq` or `sender`: use `msg.fields["name"]` for PARAM_VALUE's."""

    __slots__ = ("name", "fields", "seq", "sender")

    def __init__(self, name: str, fields: Mapping[str, Any], seq: int = 0, sender: str = "FISH"):
        self.name = name
        self.fields = fields
        self.seq = seq
        self.sender = sender

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Message)
                and (self.name, self.seq, self.sender) == (other.name, other.seq, other.sender)
                and dict(self.fields) == dict(other.fields))

    def __repr__(self) -> str:
        return f"Message(name={self.name!r}, fields={dict(self.fields)!r}, seq={self.seq}, sender={self.sender!r})"

    @property
    def msg_id(self) -> int:
        return MESSAGES[self.name]["id"]

    def __getattr__(self, item: str) -> Any:
        try:
            return self.fields[item]
        except KeyError:
            raise AttributeError(f"{self.name} has no field {item!r}") from None

    def enum_name(self, field_name: str) -> str:
        """The enum member name of an enum-typed field (e.g. msg.enum_name('mode') -> 'HEADING')."""
        unit = _field_spec(self.name, field_name)["unit"]
        return enum_member(unit, self.fields[field_name])

    def si(self, field_name: str) -> float:
        """A field in SI units (rad, rad/s, Hz, s, V; `_permille` and `_milli` as fractions), from the spec."""
        from protocol import units

        return units.to_si(self.name, field_name, self.fields[field_name])

    def enum_flags(self, field_name: str) -> list[str]:
        """The member names set in a bit-set field (msg.enum_flags('fault_flags') -> ['LINK_LOSS'])."""
        unit = _field_spec(self.name, field_name)["unit"]
        value = self.fields[field_name]
        return [key for key, bit in ENUMS[unit].items() if bit and value & bit]


def enum_member(enum: str, value: int) -> str:
    for key, v in ENUMS[enum].items():
        if v == value:
            return key
    return str(value)


def _field_spec(name: str, field_name: str) -> dict[str, Any]:
    for f in MESSAGES[name]["field_list"]:
        if f["name"] == field_name:
            return f
    raise ValueError(f"{name}.{field_name}: unknown field")


def _message(name: str | int) -> dict[str, Any]:
    if isinstance(name, int):
        if name not in MESSAGES_BY_ID:
            raise ValueError(f"msg_id: unknown message id {name}")
        return MESSAGES_BY_ID[name]
    if name not in MESSAGES:
        raise ValueError(f"message: unknown message {name!r}")
    return MESSAGES[name]


def crc_of(body: bytes, crc_extra: int) -> int:
    """The frame CRC of LEN..PAYLOAD followed by CRC_EXTRA."""
    return crc16(bytes((crc_extra,)), crc16(body))


def _check_fields(message: dict[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    name = message["name"]
    known = {f["name"]: f for f in message["field_list"]}
    for key in values:
        if key not in known:
            raise ValueError(f"{name}.{key}: unknown field")
    out: dict[str, Any] = {}
    for fname, f in known.items():
        value = values.get(fname, "" if f["base"] == "char" else 0)
        if f["base"] == "char":
            if not isinstance(value, str):
                raise ValueError(f"{name}.{fname}: expected str, got {type(value).__name__}")
            try:
                encoded = value.encode("ascii")
            except UnicodeEncodeError:
                raise ValueError(f"{name}.{fname}: not ASCII") from None
            if len(encoded) > f["size"] or "\0" in value:
                raise ValueError(f"{name}.{fname}: longer than {f['size']} characters or contains NUL")
        else:
            if isinstance(value, str) and f["unit"] in ENUMS:
                if value not in ENUMS[f["unit"]]:
                    raise ValueError(f"{name}.{fname}: {value!r} is not a {f['unit']} member")
                value = ENUMS[f["unit"]][value]
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name}.{fname}: expected int, got {type(value).__name__}")
            size, signed, _ = protocol.FIELD_TYPES[f["base"]]
            lo, hi = (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1) if signed else (0, (1 << (8 * size)) - 1)
            if not lo <= value <= hi:
                raise ValueError(f"{name}.{fname}: {value} is outside [{lo}, {hi}]")
        out[fname] = value
    return out


def _sender_flag(message: dict[str, Any], sender: str | None) -> int:
    if sender is None:
        sender = "FISH" if message["from"] == "fish" else "HOST"
    if sender not in SENDERS:
        raise ValueError(f"sender: {sender!r} is not HOST or FISH")
    flag = SENDERS.index(sender)
    if flag not in message["senders"]:
        raise ValueError(f"{message['name']}: only the {message['from']} sends it, not the {sender.lower()}")
    return flag


def encode(message_name: str | int, /, *, seq: int = 0, sender: str | None = None, **values: Any) -> bytes:
    """One frame of message `message_name` (name or id) from `sender` ("HOST" or "FISH"; by default the side
    the spec says sends it, the host for HEARTBEAT); missing fields are 0 (or ""). ValueError names a bad
    field."""
    message = _message(message_name)
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= 255:
        raise ValueError(f"seq: {seq!r} is not 0..255")
    flags = _sender_flag(message, sender)
    payload = PAYLOADS[message["name"]].build(_check_fields(message, values))
    body = bytes((len(payload), flags, seq, message["id"])) + payload
    crc = crc_of(body, message["crc_extra"])
    return SYNC + body + bytes((crc & 0xFF, crc >> 8))


def decode_frame(frame: bytes | bytearray | memoryview) -> Message:
    """One complete frame to a Message; ValueError if it is not a valid frame of a known message."""
    frame = bytes(frame)
    if len(frame) < OVERHEAD or frame[:2] != SYNC:
        raise ValueError("frame: no sync, or too short")
    length, msg_id = frame[2], frame[5]
    if len(frame) != OVERHEAD + length:
        raise ValueError(f"frame: LEN says {OVERHEAD + length} bytes, got {len(frame)}")
    message = _message(msg_id)
    if length != message["payload_size"]:
        raise ValueError(f"frame: {message['name']} has {message['payload_size']} payload bytes, LEN is {length}")
    if frame[3] & ~FROM_FISH or (frame[3] & FROM_FISH) not in message["senders"]:
        raise ValueError(f"frame: FLAGS 0x{frame[3]:02X} is not a {message['name']} frame (reserved bit, or the "
                         f"wrong sender)")
    return _checked_message(frame)


def _checked_message(frame: bytes) -> Message:
    """A frame of a known message with the right length: check the CRC, unpack."""
    message = MESSAGES_BY_ID[frame[5]]
    if crc16(message["crc_extra_byte"], crc16(frame[2:-2])) != frame[-2] | (frame[-1] << 8):
        raise CrcMismatchError("frame: bad CRC")
    return Message(message["name"], _UNPACKERS[message["name"]].unpack(frame[HEADER_LEN:-2]), frame[4],
                   SENDERS[frame[3] & FROM_FISH])


def parse_frame(frame: bytes) -> Message:
    """decode_frame() through the declarative FRAME and payload structures (slower; used to cross-check)."""
    c = FRAME.parse(bytes(frame))
    message = _message(c.msg_id)
    if crc_of(bytes(frame)[2:-2], message["crc_extra"]) != c.crc:
        raise ValueError("frame: bad CRC")
    fields = PAYLOADS[message["name"]].parse(c.payload)
    return Message(message["name"], {k: v for k, v in fields.items() if k != "_io"}, c.seq,
                   SENDERS[c.flags & FROM_FISH])


class FishlinkFramer:
    """fishlink framing for StreamDecoder: a header of a message its FLAGS side never sends, or with a
    reserved flag, is not a frame."""

    sync = SYNC
    header_len = HEADER_LEN
    max_frame_len = OVERHEAD + max(m["payload_size"] for m in MESSAGES.values())

    def frame_length(self, buf: bytearray, i: int) -> int:
        message = MESSAGES_BY_ID.get(buf[i + 5])
        flags = buf[i + 3]
        if (message is None or message["payload_size"] != buf[i + 2] or flags & ~FROM_FISH
                or flags not in message["senders"]):
            return -1
        return OVERHEAD + buf[i + 2]

    def check_and_decode(self, frame: bytes) -> Message:
        return _checked_message(frame)


@dataclass
class LinkStream:
    """Bytes in, Messages from `sender` out ("FISH": what a host hears, the default; "HOST": what a fish
    hears), with counters: frames, crc_errors, garbage_bytes, lost_frames (sequence gaps), and `foreign`:
    valid frames from the other side (our own, echoed back), dropped."""

    sender: str | None = "FISH"  # None: both sides (a tool decoding a capture)
    decoder: StreamDecoder[Message] = field(default_factory=lambda: StreamDecoder(FishlinkFramer()))
    lost_frames: int = 0
    foreign: int = 0
    _last_seq: int | None = None

    @property
    def counters(self) -> DecoderCounters:
        return self.decoder.counters

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        return self._account(self.decoder.feed(data))

    def flush(self) -> list[Message]:
        return self._account(self.decoder.flush())

    def _account(self, messages: list[Message]) -> list[Message]:
        out = []
        for msg in messages:
            if self.sender is not None and msg.sender != self.sender:
                self.foreign += 1
                continue
            if self._last_seq is not None:
                self.lost_frames += (msg.seq - self._last_seq - 1) & 0xFF
            self._last_seq = msg.seq
            out.append(msg)
        return out
