"""Property tests: the two implementations agree, streams survive any split, garbage never breaks them."""

from __future__ import annotations

import hypothesis.strategies as st
from hypothesis import HealthCheck, assume, given, settings

import protocol
from firmware_py.dxl2_full import FullEncoder, FullReceiver
from firmware_py.fishlink import LinkEncoder, LinkReceiver
from firmware_py.gen import fishlink_msgs
from firmware_py.msgfields import fields as field_names
from firmware_py.msgfields import get_field, set_field
from firmware_py.signing import FrameMac, write_ts
from protocol import dxl, fishlink

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CLASSES = {cls.NAME: cls for cls in fishlink_msgs.MESSAGE_CLASSES}
LINK = protocol.fishlink_spec()

# bytes rich in the stuffing pattern
_chunks = st.sampled_from([b"\xff", b"\xfd", b"\xff\xff\xfd", b"\xff\xff\xfd\xfd", b"\x00", b"\x55"])
stuffy_bytes = (
    st.lists(st.one_of(_chunks, st.binary(max_size=4)), max_size=20).map(b"".join).filter(lambda b: len(b) <= 80)
)
dxl_ids = st.one_of(st.integers(0, 252), st.just(254))


def _feed_in_chunks(rx, data: bytes, step: int, drain) -> None:
    """Feed a firmware receiver as the firmware does: a chunk (as much of it as fits), then every frame."""
    for i in range(0, len(data), step):
        chunk = data[i : i + step]
        taken = 0
        while taken < len(chunk):
            taken += rx.feed(chunk, len(chunk) - taken, taken)
            drain(False)
    drain(True)


# -- DYNAMIXEL --------------------------------------------------------------------------------------
def _firmware_decode(data: bytes, chunk: int = 0) -> list[tuple]:
    rx = FullReceiver(512)
    out = []

    def drain(idle):
        while (m := rx.poll_packet(idle)) > 0:
            out.append(_fw_tuple(rx, m))

    _feed_in_chunks(rx, data, chunk or max(1, len(data)), drain)
    assert rx.overflows == 0 or chunk == 0
    return out


def _fw_tuple(rx: FullReceiver, m: int) -> tuple:
    error = None if rx.error < 0 else rx.error
    return rx.id, rx.instruction, error, bytes(rx.packet[rx.params_start : m])


def _host_decode(data: bytes, chunk: int = 0) -> list[tuple]:
    stream = dxl.stream_decoder(512)
    out = []
    step = chunk or max(1, len(data))
    for i in range(0, len(data), step):
        out += stream.feed(data[i : i + step])
    out += stream.flush()
    return [(p.id, p.instruction, p.error, p.params) for p in out]


@SETTINGS
@given(dxl_id=dxl_ids, instruction=st.integers(0, 255).filter(lambda i: i != 0x55), params=stuffy_bytes)
def test_dxl_instructions_agree_both_ways(dxl_id, instruction, params):
    host = dxl.encode_raw(dxl_id, instruction, params)
    enc = FullEncoder(256)
    firmware = bytes(enc.view(enc.raw(dxl_id, instruction, params, len(params))))
    assert firmware == host
    assert dxl.decode_packet(firmware).params == params
    assert dxl.parse_packet(firmware) == dxl.decode_packet(firmware)
    assert _firmware_decode(host) == [(dxl_id, instruction, None, params)]


@SETTINGS
@given(dxl_id=st.integers(0, 252), error=st.integers(0, 255), data=stuffy_bytes)
def test_dxl_statuses_agree_both_ways(dxl_id, error, data):
    host = dxl.encode_status(dxl_id, error, data)
    enc = FullEncoder(256)
    assert bytes(enc.view(enc.status(dxl_id, error, data, len(data)))) == host
    p = dxl.decode_packet(host)
    assert (p.id, p.error, p.params) == (dxl_id, error, data)
    assert dxl.parse_packet(host) == p
    assert _firmware_decode(host) == [(dxl_id, 0x55, error, data)]


@SETTINGS
@given(blocks=st.lists(st.tuples(st.integers(0, 255), st.integers(0, 252), stuffy_bytes), min_size=1, max_size=4))
def test_fast_read_replies_are_not_stuffed_and_decode_in_both(blocks):
    wire = dxl.encode_fast_status(blocks)
    lens = [len(d) for _, _, d in blocks]
    assert dxl.split_fast_status(dxl.decode_packet(wire), lens) == [(e, i, bytes(d)) for e, i, d in blocks]
    rx = FullReceiver(512)
    rx.feed(wire)
    assert rx.poll_packet() and rx.fast_blocks_ok(lens, len(lens))
    for k, (error, dxl_id, data) in enumerate(blocks):
        off = 8 + sum(n + 4 for n in lens[:k]) + 2
        assert (rx.packet[off - 2], rx.packet[off - 1], bytes(rx.packet[off : off + len(data)])) == (
            error,
            dxl_id,
            data,
        )


@SETTINGS
@given(
    values=st.dictionaries(st.integers(0, 252), st.integers(-(2**31), 2**32 - 1), min_size=1, max_size=6),
    address=st.integers(0, 65535),
)
def test_sync_write_fast_path_equals_the_declarative_build(values, address):
    items = [{"id": i, "data": (v & 0xFFFFFFFF).to_bytes(4, "little")} for i, v in values.items()]
    declarative = dxl.build_instruction("SYNC_WRITE", 254, address=address, length=4, items=items)
    assert dxl.encode_sync_write(address, 4, values) == declarative
    enc = FullEncoder(256)
    assert bytes(enc.view(enc.sync_write(address, 4, list(values), list(values.values()), len(values)))) == declarative
    assert dxl.parse_packet(declarative) == dxl.decode_packet(declarative)
    assert [(c.id, c.data) for c in dxl.decode_packet(declarative).fields()["items"]] == [
        (i["id"], i["data"]) for i in items
    ]


# -- fishlink -----------------------------------------------------------------------------------------
def _field_strategy(f):
    if f["base"] == "char":
        return st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=f["size"])
    if f["base"] == "bytes":
        return st.binary(min_size=f["size"], max_size=f["size"])
    size, signed, _ = protocol.FIELD_TYPES[f["base"]]
    if signed:
        return st.integers(-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1)
    return st.integers(0, (1 << (8 * size)) - 1)


SIDES = ("HOST", "FISH")


@st.composite
def link_messages(draw, sender=None):
    """(name, seq, fields, sender) of a message the sender may send (any side if None)."""
    side = sender or draw(st.sampled_from(SIDES))
    message = draw(st.sampled_from([m for m in LINK["messages"] if SIDES.index(side) in m["senders"]]))
    fields = {f["name"]: draw(_field_strategy(f)) for f in message["field_list"]}
    return message["name"], draw(st.integers(0, 255)), fields, side


def _firmware_frame(name, seq, fields, sender):
    enc = LinkEncoder(sender == "FISH")
    enc.seq = seq
    msg = CLASSES[name]()
    for key, value in fields.items():
        set_field(msg, key, value)
    return bytes(enc.encode(msg))


def _firmware_link_decode(data: bytes, chunk: int = 0, sender: str = "FISH") -> list[tuple]:
    rx = LinkReceiver(sender == "FISH")
    out = []

    def drain(idle):
        while (mid := rx.poll_message(idle)) >= 0:
            cls = fishlink_msgs.MESSAGE_CLASSES[mid]
            msg = rx.decode_into(cls())
            out.append((cls.NAME, rx.seq, {key: get_field(msg, key) for key in field_names(cls)}))

    _feed_in_chunks(rx, data, chunk or max(1, len(data)), drain)
    return out


def _host_link_decode(data: bytes, chunk: int = 0, sender: str = "FISH") -> list[tuple]:
    stream = fishlink.LinkStream(sender=sender)
    out = []
    step = chunk or max(1, len(data))
    for i in range(0, len(data), step):
        out += stream.feed(data[i : i + step])
    out += stream.flush()
    return [(m.name, m.seq, dict(m.fields)) for m in out]


def _encode(name, seq, fields, sender):
    return fishlink.encode(name, seq=seq, sender=sender, **fields)


@SETTINGS
@given(link_messages())
def test_fishlink_messages_agree_both_ways(message):
    name, seq, fields, sender = message
    host = _encode(name, seq, fields, sender)
    assert _firmware_frame(name, seq, fields, sender) == host
    assert _firmware_link_decode(host, sender=sender) == [(name, seq, fields)]
    decoded = fishlink.decode_frame(host)
    assert (decoded.name, decoded.seq, decoded.sender, dict(decoded.fields)) == (name, seq, sender, fields)
    assert fishlink.parse_frame(host) == decoded  # the struct fast path agrees with the construct structure


class _FirmwareSigner:
    """The fish's signing of a frame (firmware_py.signing) at a chosen link id and timestamp."""

    def __init__(self, key, link_id, timestamp):
        self.mac, self.link_id, self.timestamp = FrameMac(key), link_id, timestamp

    def sign_into(self, b, n):
        b[n] = self.link_id
        write_ts(b, n + 1, self.timestamp >> 24, self.timestamp & 0xFFFFFF)
        self.mac.sign(b, 0, n + fishlink.SIG_LEN)


@SETTINGS
@given(link_messages(), st.binary(min_size=32, max_size=32), st.integers(0, 255), st.integers(0, (1 << 48) - 1),
       st.data())
def test_signed_frames_agree_both_ways_and_any_change_is_caught(message, key, link_id, timestamp, data):
    name, seq, fields, sender = message
    host = fishlink.encode(name, seq=seq, sender=sender, signer=fishlink.Signer(key, link_id), timestamp=timestamp,
                           **fields)
    enc = LinkEncoder(sender == "FISH")
    enc.seq = seq
    enc.signer = _FirmwareSigner(key, link_id, timestamp)
    msg = CLASSES[name]()
    for k, value in fields.items():
        set_field(msg, k, value)
    assert bytes(enc.encode(msg)) == host
    (got,) = fishlink.LinkStream(sender=sender, key=key).feed(host)
    assert (got.auth, got.link_id, got.timestamp, dict(got.fields)) == ("VERIFIED", link_id, timestamp, fields)
    rx = LinkReceiver(sender == "FISH")
    rx.feed(host)
    assert rx.poll_message() == CLASSES[name].MSG_ID and rx.signed
    assert FrameMac(key).check(rx.buf, rx.frame_start, rx.frame_len)
    # one flipped bit anywhere: never a VERIFIED frame
    at = data.draw(st.integers(0, len(host) - 1))
    bad = bytearray(host)
    bad[at] ^= 1 << data.draw(st.integers(0, 7))
    stream = fishlink.LinkStream(sender=None, key=key)
    assert all(m.auth != "VERIFIED" for m in stream.feed(bytes(bad)) + stream.flush())


@SETTINGS
@given(st.sampled_from(SIDES), st.data())
def test_fishlink_any_split_gives_the_same_frames(side, data):
    messages = data.draw(st.lists(link_messages(side), min_size=1, max_size=6))
    stream = b"".join(_encode(*m) for m in messages)
    chunk = data.draw(st.integers(1, len(stream)))
    expected = [(n, s, f) for n, s, f, _ in messages]
    assert _host_link_decode(stream, chunk, side) == expected
    assert _firmware_link_decode(stream, chunk, side) == expected
    assert _firmware_link_decode(stream, 1, side) == expected


@SETTINGS
@given(st.lists(link_messages(), min_size=1, max_size=8), st.integers(1, 40))
def test_each_side_takes_exactly_the_other_sides_frames(messages, chunk):
    """A stream that mixes both sides' frames (a fish hearing its own echo): each receiver gets the frames of
    the side it listens to, in order, and counts the others as foreign."""
    stream = b"".join(_encode(*m) for m in messages)
    for side in SIDES:
        expected = [(n, s, f) for n, s, f, who in messages if who == side]
        assert _host_link_decode(stream, chunk, side) == expected
        assert _firmware_link_decode(stream, chunk, side) == expected


@SETTINGS
@given(
    st.lists(st.tuples(dxl_ids, st.integers(0, 255).filter(lambda i: i != 0x55), stuffy_bytes), min_size=1, max_size=5),
    st.data(),
)
def test_dxl_any_split_gives_the_same_packets(packets, data):
    stream = b"".join(dxl.encode_raw(i, inst, p) for i, inst, p in packets)
    chunk = data.draw(st.integers(1, len(stream)))
    expected = [(i, inst, None, p) for i, inst, p in packets]
    assert _host_decode(stream, chunk) == expected
    assert _firmware_decode(stream, chunk) == expected
    assert _firmware_decode(stream, 1) == expected


# -- garbage, truncation, bit flips -----------------------------------------------------------------------
def _reencode_dxl(t) -> bytes:
    dxl_id, inst, error, params = t
    if error is None:
        return dxl.encode_raw(dxl_id, inst, params)
    if dxl_id == 254:
        return b""  # fast reply: checked by its own CRC below
    return dxl.encode_status(dxl_id, error, params)


@SETTINGS
@given(st.binary(max_size=600), st.integers(1, 64))
def test_random_bytes_never_break_the_decoders(data, chunk):
    host_dxl = _host_decode(data, chunk)
    fw_dxl = _firmware_decode(data, chunk)
    assert host_dxl == fw_dxl
    for side in SIDES:
        assert _host_link_decode(data, chunk, side) == _firmware_link_decode(data, chunk, side)


def _frames(draw_messages):
    return b"".join(_encode(*m) for m in draw_messages)


@SETTINGS
@given(st.lists(link_messages(), min_size=1, max_size=4), st.data())
def test_bit_flips_and_truncation_never_yield_a_bad_frame(messages, data):
    stream = bytearray(_frames(messages))
    for _ in range(data.draw(st.integers(1, 6))):
        bit = data.draw(st.integers(0, 8 * len(stream) - 1))
        stream[bit // 8] ^= 1 << (bit % 8)
    cut = data.draw(st.integers(0, len(stream)))
    stream = bytes(stream[:cut])
    for side in SIDES:
        decoded = _host_link_decode(stream, 0, side)
        assert decoded == _firmware_link_decode(stream, 0, side)
        for name, seq, fields in decoded:
            # whatever came out is a frame whose CRC is right (re-encoding gives bytes present in the input)
            assert _encode(name, seq, fields, side) in stream


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 252), st.integers(0, 255), stuffy_bytes), min_size=1, max_size=3), st.data())
def test_dxl_bit_flips_never_yield_a_bad_packet(statuses, data):
    stream = bytearray(b"".join(dxl.encode_status(*s) for s in statuses))
    for _ in range(data.draw(st.integers(1, 6))):
        bit = data.draw(st.integers(0, 8 * len(stream) - 1))
        stream[bit // 8] ^= 1 << (bit % 8)
    stream = bytes(stream)
    decoded = _host_decode(stream)
    assert decoded == _firmware_decode(stream)
    for t in decoded:
        # a packet that came out is one whose CRC-valid bytes were in the input (our stuffing is canonical)
        wire = _reencode_dxl(t)
        assert wire in stream


@SETTINGS
@given(link_messages(), st.binary(max_size=300), st.binary(max_size=300))
def test_a_valid_fishlink_frame_in_garbage_is_always_recovered(message, before, after):
    name, seq, fields, side = message
    frame = _encode(name, seq, fields, side)
    stream = before + frame + after
    # the (astronomically rare) case where garbage holds another CRC-valid frame overlapping ours
    assume(frame not in before[1:] + frame[:-1])
    assert (name, seq, fields) in _host_link_decode(stream, 0, side)
    assert (name, seq, fields) in _firmware_link_decode(stream, 0, side)
    assert (name, seq, fields) in _firmware_link_decode(stream, 7, side)


@SETTINGS
@given(st.integers(0, 252), st.integers(0, 255), stuffy_bytes, st.binary(max_size=300), st.binary(max_size=300))
def test_a_valid_dxl_packet_in_garbage_is_always_recovered(dxl_id, error, data, before, after):
    packet = dxl.encode_status(dxl_id, error, data)
    stream = before + packet + after
    expected = (dxl_id, 0x55, error, data)
    assert expected in _host_decode(stream)
    assert expected in _firmware_decode(stream)
    assert expected in _firmware_decode(stream, 5)


def test_counters_account_for_garbage_and_bad_crcs():
    frame = fishlink.encode("HEARTBEAT", seq=1, mode="IDLE", sender="FISH")
    bad = bytearray(fishlink.encode("HEARTBEAT", seq=2, sender="FISH"))
    bad[-1] ^= 0xFF
    lost = fishlink.encode("HEARTBEAT", seq=5, sender="FISH")
    stream = fishlink.LinkStream()
    out = stream.feed(b"\x00\x01\x02" + frame + bytes(bad) + lost)
    assert [m.seq for m in out] == [1, 5]
    assert stream.counters.crc_errors == 1
    assert stream.counters.garbage_bytes == 3 + len(bad)  # every byte not in a delivered frame is counted
    assert stream.lost_frames == 3  # 2, 3 and 4 never arrived
    rx = LinkReceiver(from_fish=True)
    rx.feed(b"\x00\x01\x02" + frame + bytes(bad) + lost)
    seqs = []
    while rx.poll_message() >= 0:
        seqs.append(rx.seq)
    assert seqs == [1, 5] and rx.crc_errors == 1 and rx.lost_frames == 3
    assert rx.garbage_bytes == stream.counters.garbage_bytes


def test_firmware_receiver_takes_what_fits_and_loses_nothing():
    """A feed larger than the room takes what fits and says how much (the rest is the caller's, counted in
    `overflows`); after a poll the rest fits, and every byte ends up in a frame or counted as garbage."""
    rx = FullReceiver(64, 64)
    assert rx.feed(b"\x00" * 200) == 128 and rx.overflows == 72
    ping = dxl.encode_ping(3)
    assert rx.poll_packet() == 0 and rx.garbage_bytes == 128
    data = b"\x00" * 72 + ping
    assert rx.feed(data) == len(data)
    assert rx.poll_packet() and rx.id == 3 and rx.garbage_bytes == 200


class _Uart:
    """Serves a byte string to fill() in reads of whatever the buffer takes."""

    def __init__(self, data: bytes):
        self.data = data

    def recv_into(self, buf) -> int:
        n = min(len(buf), len(self.data))
        buf[:n] = self.data[:n]
        self.data = self.data[n:]
        return n


@SETTINGS
@given(st.lists(st.one_of(link_messages("HOST"), st.binary(max_size=90)), max_size=30))
def test_fill_from_a_port_never_drops_a_byte(parts):
    """Frames and garbage read straight from a port: every frame found, every other byte counted, no overflow."""
    data = b"".join(_encode(*p) if isinstance(p, tuple) else p for p in parts)
    rx = LinkReceiver(from_fish=False)
    port = _Uart(data)
    found = []
    while rx.fill(port):
        while rx.poll_message() >= 0:
            found.append(rx.frame_len)
    while rx.poll_message(True) >= 0:
        found.append(rx.frame_len)
    assert rx.overflows == 0
    assert sum(found) + rx.garbage_bytes + rx.pending() == len(data)
    frames = [_encode(*p) for p in parts if isinstance(p, tuple)]
    assume(not any(f in g for f in frames for g in parts if isinstance(g, bytes)))  # garbage holding a frame
    assert found == [len(f) for f in frames]
