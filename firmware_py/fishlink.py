"""fishlink codec for MicroPython: frame encoder and streaming receiver, allocation-free after init.

Frame: A5 5A LEN FLAGS SEQ MSGID PAYLOAD[LEN] CRC_L CRC_H [LINK_ID TIMESTAMP[6] SIGNATURE[6]]. FLAGS bit 0
(FROM_FISH) says which side sent the frame, bit 1 (SIGNED) that the signature block follows (firmware_py.signing
makes and checks it); the CRC-16/BUYPASS covers LEN..PAYLOAD and then the message's CRC_EXTRA byte, so a peer built from
another spec fails the CRC (as in MAVLink). The message classes (`firmware_py.gen.fishlink_msgs`) are
generated from `protocol/fishlink.json`; a u32 field is two attributes, `<name>_hi` and `<name>_lo`. By-name
field access (get_field, set_field) is in firmware_py.msgfields, which the fish does not import.

    enc = LinkEncoder(from_fish=True)
    port.send(enc.encode(telemetry))      # a pre-sliced memoryview, valid until the next encode
    rx = LinkReceiver(from_fish=False)    # takes the host's frames; the fish's own (an echo) are refused
    while rx.fill(port):                  # or rx.feed(chunk, k)
        mid = rx.poll_message()
        while mid >= 0:
            if mid == Command.MSG_ID:
                rx.decode_into(command)
            mid = rx.poll_message()
"""

from firmware_py.framing import FrameReceiver, copy_bytes, crc16, crc16_byte
from firmware_py.gen.fishlink_msgs import (
    CRC_EXTRA,
    FRAME_FLAG_FROM_FISH,
    FRAME_FLAG_SIGNED,
    HEADER_LEN,
    MAX_MSG_ID,
    MAX_PAYLOAD,
    OVERHEAD,
    PAYLOAD_LEN,
    SENDERS,
    SIG_LEN,
    SYNC0,
    SYNC1,
)

_SYNC = bytes((SYNC0, SYNC1))
_FLAGS_KNOWN = FRAME_FLAG_FROM_FISH | FRAME_FLAG_SIGNED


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
    """The text of a char[N] field, up to the first NUL, or None if it is not ASCII (the spec's char[N]; a byte
    from outside is never decoded as UTF-8, which raises on a bad sequence). Allocates: not for the hot path."""
    n = 0
    while n < len(src) and src[n]:
        if src[n] > 0x7F:
            return None
        n += 1
    return bytes(src[:n]).decode()


class LinkEncoder:
    """Encodes messages into one frame buffer; keeps the sender's sequence number and direction flag. With a
    `signer` (an object with sign_into(buf, n): write the signature block after the n-byte frame), every frame
    is SIGNED."""

    def __init__(self, from_fish=True):
        self.flags = FRAME_FLAG_FROM_FISH if from_fish else 0
        self.buf = bytearray(OVERHEAD + MAX_PAYLOAD + SIG_LEN)
        self.buf[0] = SYNC0  # every frame's first two bytes, written once
        self.buf[1] = SYNC1
        self._mv = memoryview(self.buf)
        # the frame's view per message id (signed: + SIG_LEN), made when that message is first sent: a side
        # sends half the messages only
        self._views = [None] * (2 * (MAX_MSG_ID + 1))
        self.seq = 0
        self.signer = None

    def encode(self, msg):
        """Frame `msg`; return a memoryview of the frame (valid until the next encode)."""
        b = self.buf  # (few locals, no nested call: this frame stays off the heap; SYNC is in b[0:2] already)
        n = msg.PAYLOAD_LEN
        k = msg.MSG_ID
        msg.pack_into(b, HEADER_LEN)
        b[2] = n
        b[3] = self.flags if self.signer is None else self.flags | FRAME_FLAG_SIGNED
        b[4] = self.seq
        b[5] = k
        b[HEADER_LEN + n] = msg.CRC_EXTRA  # covered, never sent: the CRC runs over it in one call, then writes here
        crc = crc16(b, 2, HEADER_LEN + n + 1, 0)
        b[HEADER_LEN + n] = crc & 0xFF
        b[HEADER_LEN + n + 1] = crc >> 8
        self.seq = (self.seq + 1) & 0xFF
        if self.signer is not None:
            self.signer.sign_into(b, OVERHEAD + n)
            k += MAX_MSG_ID + 1
            n += SIG_LEN
        b = self._views[k]  # (b, the frame's view now: one local fewer)
        if b is None:
            b = self._views[k] = self._mv[:OVERHEAD + n]
        return b


class PayloadFrame:
    """A message of class `cls` whose payload its sender writes in place, into `payload` (the fish's TELEMETRY,
    HEARTBEAT and HEADING_SAMPLE: firmware_py.telemetry, at the generated offsets <MESSAGE>_<FIELD>_AT): no object
    of its fields to fill and then pack. LinkEncoder.encode() takes it as a message; its pack_into copies the
    payload."""

    def __init__(self, cls):
        self.MSG_ID = cls.MSG_ID
        self.PAYLOAD_LEN = cls.PAYLOAD_LEN
        self.CRC_EXTRA = cls.CRC_EXTRA
        self.payload = bytearray(cls.PAYLOAD_LEN)

    def pack_into(self, b, o):
        copy_bytes(self.payload, 0, self.PAYLOAD_LEN, b, o)


def _longest(from_fish):
    """The longest frame the other side can send (what a receiver must hold)."""
    bit = 2 if from_fish else 1
    top = 0
    for mid in range(MAX_MSG_ID + 1):
        if SENDERS[mid] & bit and PAYLOAD_LEN[mid] > top:
            top = PAYLOAD_LEN[mid]
    return OVERHEAD + top + SIG_LEN


class LinkReceiver(FrameReceiver):
    """Streaming fishlink receiver for the frames of one side (`from_fish`: the fish's, else the host's).
    After poll_message() returns an id, `seq` is the frame's sequence number and decode_into(msg) fills a
    message object. A header that side cannot send (a message it never sends, a reserved flag) is not a
    frame; a valid frame from the other side (our own, echoed back) is counted in `foreign` and dropped,
    its bytes in `garbage_bytes`. `lost_frames` counts sequence gaps. `frame_len` and `signed` describe the
    last frame (a signed one ends in the signature block, which the link server checks)."""

    SYNC = _SYNC
    HEADER_LEN = HEADER_LEN

    def __init__(self, from_fish=False, chunk=128):
        # a header must name a message one of the two sides can send; the longest such frame must fit
        FrameReceiver.__init__(self, max(_longest(True), _longest(False)), chunk)
        self.want = FRAME_FLAG_FROM_FISH if from_fish else 0
        self.msg_id = -1
        self.seq = -1
        self.lost_frames = 0
        self.foreign = 0
        self.frame_len = 0
        self.signed = False
        self._last_seq = -1

    def frame_length(self, i):
        b = self.buf
        flags = b[i + 3]
        mid = b[i + 5]
        if flags & ~_FLAGS_KNOWN or mid > MAX_MSG_ID or PAYLOAD_LEN[mid] != b[i + 2]:
            return -1
        if not SENDERS[mid] & (1 << (flags & FRAME_FLAG_FROM_FISH)):  # never from the side FLAGS names
            return -1
        return OVERHEAD + b[i + 2] + (SIG_LEN if flags & FRAME_FLAG_SIGNED else 0)

    def frame_ok(self, i, n):
        b = self.buf
        end = i + OVERHEAD + b[i + 2]  # the CRC is the last two bytes before any signature block
        crc = crc16_byte(crc16(b, i + 2, end - 2, 0), CRC_EXTRA[b[i + 5]])
        return (crc & 0xFF) == b[end - 2] and (crc >> 8) == b[end - 1]

    def poll_message(self, idle=False):
        """Return the id of the next valid message from the wanted side, or -1 if there is none yet."""
        b = self.buf
        while True:
            n = self.poll(idle)
            if n == 0:
                return -1
            i = self.frame_start
            if b[i + 3] & FRAME_FLAG_FROM_FISH != self.want:
                self.foreign += 1
                self.garbage_bytes += n
                continue
            seq = b[i + 4]
            if self._last_seq >= 0:
                self.lost_frames += (seq - self._last_seq - 1) & 0xFF
            self._last_seq = seq
            self.seq = seq
            self.frame_len = n
            self.signed = b[i + 3] & FRAME_FLAG_SIGNED != 0
            self.msg_id = b[i + 5]
            return self.msg_id

    def unread_signature(self):
        """The last frame's signature block failed: its bytes are scanned again as the stream (a frame cut inside
        its signature took the next frame's first bytes as the rest of it, and swallowed that frame)."""
        self.r = self.frame_start + self.frame_len - SIG_LEN

    def decode_into(self, msg):
        """Unpack the last message's payload into msg (of the class whose MSG_ID poll_message returned)."""
        if msg.MSG_ID != self.msg_id:
            raise ValueError("msg: wrong class for this frame")
        msg.unpack_from(self.buf, self.frame_start + HEADER_LEN)
        return msg
