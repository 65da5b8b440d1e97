"""Bad input to encoders raises ValueError naming the field; bad frames are counted and skipped."""

from __future__ import annotations

import pytest

from firmware_py.dxl2_full import FullEncoder, FullReceiver
from firmware_py.fishlink import LinkEncoder, set_text
from firmware_py.gen.fishlink_msgs import Command, CommandAck, Telemetry
from firmware_py.msgfields import set_field
from protocol import dxl, fishlink


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"freq_mhz": 70000}, "COMMAND.freq_mhz"),
        ({"theta2_mrad": -40000}, "COMMAND.theta2_mrad"),
        ({"freq_mhz": 1.5}, "COMMAND.freq_mhz"),
        ({"freq_mhz": "fast"}, "COMMAND.freq_mhz"),
        ({"command": "LEAP"}, "COMMAND.command"),
        ({"speed": 3}, "COMMAND.speed"),
        ({"token": True}, "COMMAND.token"),
    ],
)
def test_host_fishlink_encoder_names_the_bad_field(kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        fishlink.encode("COMMAND", **kwargs)


def test_host_fishlink_encoder_other_errors():
    with pytest.raises(ValueError, match="STATUS_TEXT.text"):
        fishlink.encode("STATUS_TEXT", text="x" * 51)
    with pytest.raises(ValueError, match="STATUS_TEXT.text"):
        fishlink.encode("STATUS_TEXT", text="caf\u00e9")
    with pytest.raises(ValueError, match="message"):
        fishlink.encode("WARP")
    with pytest.raises(ValueError, match="seq"):
        fishlink.encode("HEARTBEAT", seq=256)
    assert fishlink.decode_frame(fishlink.encode("COMMAND", command="SWIM")).enum_name("command") == "SWIM"


@pytest.mark.parametrize(
    "field,value",
    [
        ("freq_mhz", 65536),
        ("theta2_mrad", 32768),
        ("target_mrad", -32769),
        ("token", -1),
        ("command", 1.0),
        ("command", "2"),
    ],
)
def test_firmware_fishlink_pack_names_the_bad_field(field, value):
    msg = Command()
    setattr(msg, field, value)
    with pytest.raises(ValueError, match=f"COMMAND.{field}"):
        LinkEncoder().encode(msg)


def test_firmware_fishlink_other_errors():
    with pytest.raises(ValueError, match="COMMAND.speed"):
        set_field(Command(), "speed", 1)
    with pytest.raises(ValueError, match="text"):
        set_text(CommandAck().detail, "x" * 41)
    tel = Telemetry()
    with pytest.raises(ValueError, match="TELEMETRY.time_ms"):
        set_field(tel, "time_ms", 2**32)
    tel.time_ms_hi = 65536  # a u32 is two 16-bit halves in the firmware
    with pytest.raises(ValueError, match="TELEMETRY.time_ms"):
        LinkEncoder().encode(tel)
    set_field(tel, "time_ms", 2**32 - 1)
    assert (tel.time_ms_hi, tel.time_ms_lo) == (65535, 65535)
    LinkEncoder().encode(tel)  # the largest u32 is fine


@pytest.mark.parametrize(
    "call,field",
    [
        (lambda e: e.ping(300), "id"),
        (lambda e: e.ping(253), "id"),
        (lambda e: e.read(254, 132, 4), "id"),  # READ is unicast only
        (lambda e: e.read(1, -1, 4), "address"),
        (lambda e: e.read(1, 132, 70000), "length"),
        (lambda e: e.write(1, 116, 2**32, 4), "value"),
        (lambda e: e.write(1, 64, 256, 1), "value"),
        (lambda e: e.write(1, 64, 1.0, 1), "value"),
        (lambda e: e.write(1, 64, 1, 3), "size"),
        (lambda e: e.sync_write(116, 4, [1, 300], [0, 0], 2), "ids"),
        (lambda e: e.sync_write(116, 2, [1, 2], [0, 70000], 2), "values"),
        (lambda e: e.sync_read(132, 4, [1, 2], 3), "n"),
        (lambda e: e.factory_reset(1, 7), "option"),
        (lambda e: e.raw(1, 2, bytes(200), 200), "packet"),
    ],
)
def test_firmware_dxl_encoder_names_the_bad_field(call, field):
    with pytest.raises(ValueError, match=field):
        call(FullEncoder())


@pytest.mark.parametrize(
    "call,field",
    [
        (lambda: dxl.build_instruction("READ", 1, address=132), "length"),
        (lambda: dxl.build_instruction("READ", 1, address=132, length=4, speed=3), "speed"),
        (lambda: dxl.build_instruction("READ", 1, address=70000, length=4), "address"),
        (lambda: dxl.build_instruction("READ", 1, address="x", length=4), "address"),
        (lambda: dxl.build_instruction("JUMP", 1), "instruction"),
        (lambda: dxl.build_instruction("PING", 999), "id"),
        (lambda: dxl.encode_sync_write(116, 4, {1: 2**32}), r"values\[1\]"),
        (lambda: dxl.encode_sync_write(116, 4, {1: 0.5}), r"values\[1\]"),
        (lambda: dxl.encode_sync_write(116, 3, {1: 1}), "size"),
        (lambda: dxl.encode_sync_write(116, 4, {}), "values"),
        (lambda: dxl.encode_sync_write(116, 4, {300: 1}), "id"),
        (lambda: dxl.encode_status(1, 300), "error"),
        (lambda: dxl.encode_fast_status([]), "blocks"),
    ],
)
def test_host_dxl_encoder_names_the_bad_field(call, field):
    with pytest.raises(ValueError, match=field):
        call()


def test_corrupt_frames_are_counted_and_skipped():
    good = dxl.encode_ping(1)
    bad = bytearray(dxl.encode_ping(2))
    bad[-2] ^= 1
    stream = dxl.stream_decoder()
    out = stream.feed(b"\xff\xff" + bytes(bad) + good)
    assert [p.id for p in out] == [1]
    assert stream.counters.crc_errors == 1 and stream.counters.garbage_bytes == 2 + len(bad)  # every byte
    rx = FullReceiver()
    rx.feed(b"\xff\xff" + bytes(bad) + good)
    assert rx.poll_packet() and rx.id == 1 and rx.crc_errors == 1
    assert rx.garbage_bytes == stream.counters.garbage_bytes
    with pytest.raises(dxl.CrcError):
        dxl.decode_packet(bad)
    with pytest.raises(ValueError, match="LENGTH"):
        dxl.decode_packet(good + b"\x00")
    with pytest.raises(ValueError, match="bad CRC"):
        fishlink.decode_frame(fishlink.encode("HEARTBEAT")[:-1] + b"\x00")


def test_a_crc_valid_status_without_error_byte_is_malformed_not_fatal():
    # LENGTH 3: instruction 0x55 and CRC, no error byte
    raw = dxl.encode_raw(1, 0x55, b"")
    stream = dxl.stream_decoder()
    assert stream.feed(raw + dxl.encode_ping(4)) and stream.counters.malformed == 1
    rx = FullReceiver()
    rx.feed(raw + dxl.encode_ping(4))
    assert rx.poll_packet() and rx.id == 4 and rx.malformed == 1
