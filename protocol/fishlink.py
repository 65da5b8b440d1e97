"""fishlink on the host: one `construct` structure per message, built from `protocol/fishlink.json`.

    frame = encode("COMMAND", seq=3, token=7, command="SWIM", freq_mhz=1000)   # from the host
    stream = LinkStream(sender="HOST")                                         # what the fish hears
    for msg in stream.feed(frame):
        msg.name, msg.seq, msg.freq_mhz, msg.sender

Frame: A5 5A LEN FLAGS SEQ MSGID PAYLOAD CRC_L CRC_H [LINK_ID TIMESTAMP[6] SIGNATURE[6]]. FLAGS bit 0
(FROM_FISH) says which side sent it; bit 1 (SIGNED) that the signature block follows (`Signer` makes it, a
`LinkStream` with a key checks it: `msg.auth`). The
CRC-16/BUYPASS (crcmod) covers LEN..PAYLOAD and then the message's CRC_EXTRA byte, which is not sent: a peer
built from a different message definition fails the CRC. Enum fields take and give names (`mode="HEADING"`)
as well as numbers.
"""

from __future__ import annotations

import hashlib
import hmac
import keyword
import struct
import threading
import time
from collections.abc import Callable, Mapping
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

SIGNATURE: dict[str, Any] = SPEC["framing"]["signature"]
SIG_LEN: int = SIGNATURE["length"]
SIG_MAC_LEN = 6
KEY_BYTES: int = SIGNATURE["key_bytes"]
FISH_LINK_ID: int = SIGNATURE["fish_link_id"]
TS_EPOCH_UNIX_S: int = SIGNATURE["timestamp_epoch_unix_s"]
TS_UNIT_S: float = SIGNATURE["timestamp_unit_us"] * 1e-6
NEW_LINK_WINDOW: int = SIGNATURE["new_link_window"]
TS_MAX = (1 << 48) - 1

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
        elif f["base"] == "bytes":
            subcons.append(f["name"] / cs.Bytes(f["size"]))
        else:
            subcons.append(f["name"] / _TYPES[f["base"]])
    return cs.Struct(*subcons)


PAYLOADS: dict[str, cs.Construct] = {name: _payload_struct(m) for name, m in MESSAGES.items()}
"""The declarative payload structure of each message."""


FROM_FISH: int = ENUMS["FRAME_FLAG"]["FROM_FISH"]
SIGNED: int = ENUMS["FRAME_FLAG"]["SIGNED"]
KNOWN_FLAGS = FROM_FISH | SIGNED
# every header a frame can have: (msg id, LEN, FLAGS) -> the frame's length; any other header is not a frame (an
# unknown message, the wrong payload length, a reserved flag, or a side that never sends that message)
_FRAME_LENGTHS = {(m["id"], m["payload_size"], sender | signed):
                  OVERHEAD + m["payload_size"] + (SIG_LEN if signed else 0)
                  for m in MESSAGES.values() for sender in m["senders"] for signed in (0, SIGNED)}
SENDERS = ("HOST", "FISH")  # by the FROM_FISH bit

FRAME = cs.Struct(
    "sync" / cs.Const(SYNC),
    "length" / cs.Int8ul,
    "flags" / cs.Int8ul,
    "seq" / cs.Int8ul,
    "msg_id" / cs.Int8ul,
    "payload" / cs.Bytes(cs.this.length),
    "crc" / cs.Int16ul,
    "signature" / cs.If(cs.this.flags & SIGNED, cs.Struct(
        "link_id" / cs.Int8ul,
        "timestamp" / cs.BytesInteger(6, swapped=True),
        "mac" / cs.Bytes(SIG_MAC_LEN),
    )),
)
"""One frame as on the wire."""

AUTH_STATES = ("UNSIGNED", "SIGNED", "VERIFIED", "BAD_SIGNATURE", "REPLAYED")
"""Message.auth: no signature block; signed but not checked (no key); signed with our key; signed with another
key or altered; a good signature on a timestamp not newer than one already accepted from that link id."""


def frame_mac(key: bytes, signed_part: bytes) -> bytes:
    """The 6 signature bytes of a frame: HMAC-SHA256(key, SYNC0..CRC_H + LINK_ID + TIMESTAMP)[:6]."""
    return hmac.new(key, signed_part, hashlib.sha256).digest()[:SIG_MAC_LEN]


def wall_timestamp() -> int:
    """Now as a signing timestamp: 10 us units since 2015-01-01 UTC."""
    return int((time.time() - TS_EPOCH_UNIX_S) / TS_UNIT_S)


class Signer:
    """Signs one sender's frames with `key` (32 bytes) under `link_id`: timestamps from `clock` (default: wall
    time in 10 us units since 2015), strictly increasing even when the clock is not."""

    def __init__(self, key: bytes, link_id: int = 1, clock: Callable[[], int] = wall_timestamp):
        self.key = check_key(key)
        if isinstance(link_id, bool) or not isinstance(link_id, int) or not 0 <= link_id <= 255:
            raise ValueError(f"link_id: {link_id!r} is not 0..255")
        self.link_id = link_id
        self.clock = clock
        self.last_timestamp = -1
        self._lock = threading.Lock()

    def next_timestamp(self) -> int:
        with self._lock:
            self.last_timestamp = min(TS_MAX, max(self.clock(), self.last_timestamp + 1))
            return self.last_timestamp

    def block(self, frame: bytes, timestamp: int | None = None) -> bytes:
        """The signature block for `frame` (SYNC0..CRC_H, FLAGS with SIGNED set)."""
        ts = self.next_timestamp() if timestamp is None else timestamp
        head = bytes((self.link_id,)) + ts.to_bytes(6, "little")
        return head + frame_mac(self.key, frame + head)


def check_key(key: bytes) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
        raise ValueError(f"key: must be {KEY_BYTES} bytes")
    return bytes(key)


def wrap_key(old_key: bytes, new_key: bytes, link_id: int, timestamp: int) -> bytes:
    """KEY_SET.key for a keyed fish: the new key XOR HMAC-SHA256(old key, label + LINK_ID + TIMESTAMP)."""
    pad = hmac.new(check_key(old_key), SIGNATURE["key_wrap_label"].encode("ascii") + bytes((link_id,))
                   + timestamp.to_bytes(6, "little"), hashlib.sha256).digest()
    return bytes(a ^ b for a, b in zip(check_key(new_key), pad, strict=True))


class Message:
    """A decoded message: its name, its fields (char fields as str), the frame's sequence number and who sent
    it ("HOST" or "FISH", from FLAGS). Fields read as attributes too (`msg.freq_mhz`), except a field called
    like the message's own `name`, `fields`, `seq` or `sender`: use `msg.fields["name"]` for PARAM_VALUE's."""

    __slots__ = ("name", "fields", "seq", "sender", "auth", "link_id", "timestamp")

    def __init__(self, name: str, fields: Mapping[str, Any], seq: int = 0, sender: str = "FISH",
                 auth: str = "UNSIGNED", link_id: int | None = None, timestamp: int | None = None):
        self.name = name
        self.fields = fields
        self.seq = seq
        self.sender = sender
        self.auth = auth  # one of AUTH_STATES
        self.link_id = link_id  # of a signed frame
        self.timestamp = timestamp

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


def fields_from_json(message_name: str, fields: Mapping[str, Any]) -> dict[str, Any]:
    """Fields as JSON holds them (vectors, scenario files: bytes[N] as hex text) to what encode() takes."""
    raw = {f["name"] for f in _message(message_name)["field_list"] if f["base"] == "bytes"}
    return {k: bytes.fromhex(v) if k in raw and isinstance(v, str) else v for k, v in fields.items()}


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


_BYTES = tuple(bytes((k,)) for k in range(256))


def crc_of(body: bytes, crc_extra: int) -> int:
    """The frame CRC of LEN..PAYLOAD followed by CRC_EXTRA (one pass)."""
    return crc16(body + _BYTES[crc_extra])


def _text(raw: bytes) -> str:
    """A char[N] field's text: up to its first NUL (as CharField and the firmware's get_text)."""
    return raw.split(b"\0", 1)[0].decode("ascii")


def _compiled_decoder(message: dict[str, Any]) -> Callable[[bytes | bytearray, int], Message]:
    """decode(buf, i): the frame of `message` at buf[i:] (its length already known to be right) read in place to a
    Message: the CRC checked (CrcMismatchError), the payload unpacked by one `struct` (the layout of
    PAYLOADS[name]; the tests check they agree) into a dict of the fields. Made per message, the way namedtuple
    makes its own: construct's parser costs ~13 us a TELEMETRY, this ~2.

    The dict is the __dict__ of an object whose __init__ stores the fields as attributes, as pymavlink's messages
    do: CPython shares one key table among a class's instances (up to 30 keys), so the values go in without a
    hash insert each. TELEMETRY's 30 fields: 0.9 us, against 1.3 us for a dict display. A field name that cannot
    be an attribute (a keyword, a leading "__") falls back to the display."""
    fields = message["field_list"]
    unpack = struct.Struct(message["struct_format"])
    if len(unpack.unpack(bytes(unpack.size))) != len(fields):
        raise ValueError(f"{message['name']}: struct format and field list disagree")
    values = [f"_text(v[{k}])" if f["base"] == "char" else f"v[{k}]" for k, f in enumerate(fields)]
    names = [f["name"] for f in fields]
    crc_at = OVERHEAD + message["payload_size"] - 2
    source = (f"def decode(buf, i):\n"
              f"    if _crc(buf[i + 2:i + {crc_at}] + _EXTRA) != buf[i + {crc_at}] | buf[i + {crc_at + 1}] << 8:\n"
              f"        raise CrcMismatchError('frame: bad CRC')\n")
    if names and all(n.isidentifier() and not keyword.iskeyword(n) and not n.startswith("__") for n in names):
        stores = "".join(f"        self.{n} = {value}\n" for n, value in zip(names, values, strict=True))
        source = (f"class _Payload:\n    def __init__(self, v):\n{stores}\n" + source
                  + f"    fields = _Payload(_unpack(buf, i + {HEADER_LEN})).__dict__\n")
    else:
        display = ", ".join(f"{n!r}: {value}" for n, value in zip(names, values, strict=True))
        source += f"    v = _unpack(buf, i + {HEADER_LEN})\n    fields = {{{display}}}\n"
    source += f"    return _Message(_NAME, fields, buf[i + 4], _SENDERS[buf[i + 3] & {FROM_FISH}])\n"
    scope: dict[str, Any] = {"_crc": crc16, "_EXTRA": bytes((message["crc_extra"],)), "_unpack": unpack.unpack_from,
                             "_text": _text, "_Message": Message, "_NAME": message["name"], "_SENDERS": SENDERS,
                             "CrcMismatchError": CrcMismatchError}
    exec(source, scope)  # noqa: S102
    return scope["decode"]


_DECODERS = {m["id"]: _compiled_decoder(m) for m in MESSAGES.values()}


def _check_fields(message: dict[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    name = message["name"]
    known = {f["name"]: f for f in message["field_list"]}
    for key in values:
        if key not in known:
            raise ValueError(f"{name}.{key}: unknown field")
    out: dict[str, Any] = {}
    for fname, f in known.items():
        value = values.get(fname, "" if f["base"] == "char" else bytes(f["size"]) if f["base"] == "bytes" else 0)
        if f["base"] == "bytes":
            if not isinstance(value, (bytes, bytearray)) or len(value) != f["size"]:
                raise ValueError(f"{name}.{fname}: expected {f['size']} bytes")
            value = bytes(value)
        elif f["base"] == "char":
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


def encode(message_name: str | int, /, *, seq: int = 0, sender: str | None = None, signer: Signer | None = None,
           timestamp: int | None = None, **values: Any) -> bytes:
    """One frame of message `message_name` (name or id) from `sender` ("HOST" or "FISH"; by default the side
    the spec says sends it, the host for HEARTBEAT); missing fields are 0 (or ""). With a `signer` the frame is
    SIGNED (at `timestamp`, default the signer's next). ValueError names a bad field."""
    message = _message(message_name)
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= 255:
        raise ValueError(f"seq: {seq!r} is not 0..255")
    flags = _sender_flag(message, sender) | (SIGNED if signer is not None else 0)
    payload = PAYLOADS[message["name"]].build(_check_fields(message, values))
    body = bytes((len(payload), flags, seq, message["id"])) + payload
    crc = crc_of(body, message["crc_extra"])
    frame = SYNC + body + bytes((crc & 0xFF, crc >> 8))
    return frame + signer.block(frame, timestamp) if signer is not None else frame


def decode_frame(frame: bytes | bytearray | memoryview, key: bytes | None = None) -> Message:
    """One complete frame to a Message (a signed one checked with `key`, if given: Message.auth); ValueError if
    it is not a valid frame of a known message."""
    frame = bytes(frame)
    if len(frame) < OVERHEAD or frame[:2] != SYNC:
        raise ValueError("frame: no sync, or too short")
    length, msg_id = frame[2], frame[5]
    want = OVERHEAD + length + (SIG_LEN if frame[3] & SIGNED else 0)
    if len(frame) != want:
        raise ValueError(f"frame: LEN and FLAGS say {want} bytes, got {len(frame)}")
    message = _message(msg_id)
    if length != message["payload_size"]:
        raise ValueError(f"frame: {message['name']} has {message['payload_size']} payload bytes, LEN is {length}")
    if frame[3] & ~KNOWN_FLAGS or (frame[3] & FROM_FISH) not in message["senders"]:
        raise ValueError(f"frame: FLAGS 0x{frame[3]:02X} is not a {message['name']} frame (reserved bit, or the "
                         f"wrong sender)")
    return _checked_message(frame, 0, len(frame), key)


def _checked_message(buf: bytes | bytearray, i: int, n: int, key: bytes | None = None,
                     next_key: bytes | None = None) -> Message:
    """The frame buf[i:i + n] of a known message with the right length, read in place: check the CRC, unpack;
    a signed frame's signature is checked with `key` (auth VERIFIED or BAD_SIGNATURE; SIGNED without a key), and
    with `next_key` (a key change under way) if `key` fails."""
    msg = _DECODERS[buf[i + 5]](buf, i)
    if buf[i + 3] & SIGNED:
        end = i + n - SIG_LEN
        msg.link_id = buf[end]
        msg.timestamp = int.from_bytes(buf[end + 1 : end + 7], "little")
        if key is None:
            msg.auth = "SIGNED"
        else:
            stop = i + n - SIG_MAC_LEN
            mac = buf[stop : i + n]
            signed = buf[i:stop]
            good = hmac.compare_digest(frame_mac(key, signed), mac) or (
                next_key is not None and hmac.compare_digest(frame_mac(next_key, signed), mac))
            msg.auth = "VERIFIED" if good else "BAD_SIGNATURE"
    return msg


def parse_frame(frame: bytes) -> Message:
    """decode_frame() through the declarative FRAME and payload structures (slower; used to cross-check)."""
    c = FRAME.parse(bytes(frame))
    message = _message(c.msg_id)
    if crc_of(bytes(frame)[2 : OVERHEAD + c.length - 2], message["crc_extra"]) != c.crc:
        raise ValueError("frame: bad CRC")
    fields = PAYLOADS[message["name"]].parse(c.payload)
    msg = Message(message["name"], {k: v for k, v in fields.items() if k != "_io"}, c.seq,
                  SENDERS[c.flags & FROM_FISH])
    if c.signature is not None:
        msg.auth, msg.link_id, msg.timestamp = "SIGNED", c.signature.link_id, c.signature.timestamp
    return msg


class FishlinkFramer:
    """fishlink framing for StreamDecoder: a header of a message its FLAGS side never sends, or with a
    reserved flag, is not a frame. With a `key`, signed frames are checked (Message.auth)."""

    sync = SYNC
    header_len = HEADER_LEN
    max_frame_len = OVERHEAD + max(m["payload_size"] for m in MESSAGES.values()) + SIG_LEN

    def __init__(self, key: bytes | None = None):
        self.key = None if key is None else check_key(key)
        # a key change under way (KEY_SET sent, its ACK not yet handled): frames the fish signs with the new key
        # from its ACK on may come in the same read as the ACK, decoded before the receiver switches keys
        self.next_key: bytes | None = None

    def frame_length(self, buf: bytearray, i: int) -> int:
        return _FRAME_LENGTHS.get((buf[i + 5], buf[i + 2], buf[i + 3]), -1)

    def check_and_decode(self, buf: bytearray, i: int, n: int) -> Message:
        if buf[i + 3] & SIGNED:
            return _checked_message(buf, i, n, self.key, self.next_key)
        return _DECODERS[buf[i + 5]](buf, i)  # the common frame, one call less


@dataclass
class LinkStream:
    """Bytes in, Messages from `sender` out ("FISH": what a host hears, the default; "HOST": what a fish
    hears), with counters: frames, crc_errors, garbage_bytes, lost_frames (sequence gaps), and `foreign`:
    valid frames from the other side (our own, echoed back), dropped. With a `key`, signed frames are checked
    and a good signature on a timestamp not newer than the last accepted from its link id is REPLAYED
    (Message.auth; what to do with them is the receiver's policy)."""

    sender: str | None = "FISH"  # None: both sides (a tool decoding a capture)
    key: bytes | None = None
    decoder: StreamDecoder[Message] | None = None
    lost_frames: int = 0
    foreign: int = 0
    last_timestamps: dict[int, int] = field(default_factory=dict)  # link id -> newest accepted timestamp
    _last_seq: int | None = None

    def __post_init__(self) -> None:
        if self.decoder is None:
            self.decoder = StreamDecoder(FishlinkFramer(self.key))

    @property
    def counters(self) -> DecoderCounters:
        return self.decoder.counters

    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        return self._account(self.decoder.feed(data))

    def flush(self) -> list[Message]:
        return self._account(self.decoder.flush())

    def _account(self, messages: list[Message]) -> list[Message]:
        out = []
        sender = self.sender
        last_seq = self._last_seq
        lost = 0  # added once: a burst of frames is the hot path
        for msg in messages:
            if sender is not None and msg.sender != sender:
                self.foreign += 1
                continue
            if msg.auth == "VERIFIED":
                last = self.last_timestamps.get(msg.link_id, -1)
                if msg.timestamp <= last:
                    msg.auth = "REPLAYED"
                else:
                    self.last_timestamps[msg.link_id] = msg.timestamp
            if last_seq is not None:
                lost += (msg.seq - last_seq - 1) & 0xFF
            last_seq = msg.seq
            out.append(msg)
        self._last_seq = last_seq
        self.lost_frames += lost
        return out
