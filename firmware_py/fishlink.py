"""fishlink codec for MicroPython: frame encoder and streaming receiver, allocation-free after init.

Frame: A5 5A LEN SEQ MSGID PAYLOAD[LEN] CRC_L CRC_H; the CRC-16/BUYPASS covers LEN..PAYLOAD and then the
message's CRC_EXTRA byte, so a peer built from another spec fails the CRC (as in MAVLink). The message
classes (`firmware_py.gen.fishlink_msgs`) are generated from `protocol/fishlink.json`.

    enc = LinkEncoder()
    port.send(enc.encode(telemetry))      # a pre-sliced memoryview, valid until the next encode
    rx = LinkReceiver()
    rx.feed(chunk, k)
    mid = rx.poll_message()
    if mid == Command.MSG_ID:
        rx.decode_into(command)
"""

from firmware_py.framing import FrameReceiver, crc16, crc16_byte
from firmware_py.gen.fishlink_msgs import (
    CRC_EXTRA,
    MAX_MSG_ID,
    MAX_PAYLOAD,
    MESSAGE_CLASSES,
    OVERHEAD,
    PAYLOAD_LEN,
    SYNC0,
    SYNC1,
)

_SYNC = bytes((SYNC0, SYNC1))


def set_text(dst, text):
    """Copy text (str or bytes) into the char[N] field `dst`, NUL padded; ValueError if too long."""
    if isinstance(text, str):
        text = text.encode()
    n = len(text)
    if n > len(dst):
        raise ValueError("text: longer than the field")
    for i in range(n):
        dst[i] = text[i]
    for i in range(n, len(dst)):
        dst[i] = 0


def get_text(src):
    """The text of a char[N] field, up to the first NUL (allocates: not for the hot path)."""
    n = 0
    while n < len(src) and src[n]:
        n += 1
    return bytes(src[:n]).decode()


def set_fields(msg, **values):
    """Set fields by name; ValueError naming an unknown field (allocates: not for the hot path)."""
    for name in values:
        if name not in msg.FIELDS:
            raise ValueError(msg.NAME + "." + name + ": unknown field")
    for name in values:
        value = values[name]
        current = getattr(msg, name)
        if isinstance(current, bytearray):
            set_text(current, value)
        else:
            setattr(msg, name, value)
    return msg


class LinkEncoder:
    """Encodes messages into one frame buffer; keeps the sender's sequence number."""

    def __init__(self):
        self.buf = bytearray(OVERHEAD + MAX_PAYLOAD)
        mv = memoryview(self.buf)
        self._views = [None] * (MAX_MSG_ID + 1)
        for cls in MESSAGE_CLASSES:
            self._views[cls.MSG_ID] = mv[: OVERHEAD + cls.PAYLOAD_LEN]
        self.seq = 0

    def encode(self, msg):
        """Frame `msg`; return a memoryview of the frame (valid until the next encode)."""
        b = self.buf
        n = msg.PAYLOAD_LEN
        msg.pack_into(b, 5)
        b[0] = SYNC0
        b[1] = SYNC1
        b[2] = n
        b[3] = self.seq
        b[4] = msg.MSG_ID
        crc = crc16_byte(crc16(b, 2, 5 + n), msg.CRC_EXTRA)
        b[5 + n] = crc & 0xFF
        b[6 + n] = crc >> 8
        self.seq = (self.seq + 1) & 0xFF
        return self._views[msg.MSG_ID]


class LinkReceiver(FrameReceiver):
    """Streaming fishlink receiver. After poll_message() returns an id, `seq` is the frame's sequence
    number and decode_into(msg) fills a message object. `lost_frames` counts sequence gaps."""

    SYNC = _SYNC
    HEADER_LEN = 5

    def __init__(self, capacity=2 * (OVERHEAD + MAX_PAYLOAD)):
        FrameReceiver.__init__(self, capacity)
        self.msg_id = -1
        self.seq = -1
        self.lost_frames = 0
        self._last_seq = -1

    def frame_length(self, i):
        b = self.buf
        mid = b[i + 4]
        if mid > MAX_MSG_ID or PAYLOAD_LEN[mid] != b[i + 2]:
            return -1
        return OVERHEAD + b[i + 2]

    def frame_ok(self, i, n):
        b = self.buf
        crc = crc16_byte(crc16(b, i + 2, i + n - 2), CRC_EXTRA[b[i + 4]])
        return (crc & 0xFF) == b[i + n - 2] and (crc >> 8) == b[i + n - 1]

    def poll_message(self, idle=False):
        """Return the id of the next valid message, or -1 if there is none yet."""
        if self.poll(idle) == 0:
            return -1
        b = self.buf
        i = self.frame_start
        seq = b[i + 3]
        if self._last_seq >= 0:
            self.lost_frames += (seq - self._last_seq - 1) & 0xFF
        self._last_seq = seq
        self.seq = seq
        self.msg_id = b[i + 4]
        return self.msg_id

    def decode_into(self, msg):
        """Unpack the last message's payload into msg (of the class whose MSG_ID poll_message returned)."""
        if msg.MSG_ID != self.msg_id:
            raise ValueError("msg: wrong class for this frame")
        msg.unpack_from(self.buf, self.frame_start + 5)
        return msg
