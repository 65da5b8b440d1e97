"""Every golden vector through every implementation: host (construct + crcmod), firmware on CPython,
and firmware under the real MicroPython unix port."""

from __future__ import annotations

import pytest

import protocol
from firmware_py.dxl2_full import FullEncoder, FullReceiver
from firmware_py.fishlink import LinkEncoder, LinkReceiver
from firmware_py.gen import fishlink_msgs
from firmware_py.msgfields import get_field, set_field
from protocol import dxl, fishlink

from .helpers import VECTOR_DIR, run_cpython, run_micropython

DXL_VECTORS = [
    v
    for name in ("dxl_emanual", "dxl_stuffing", "dxl_xc430")
    for v in protocol.vectors(name)
    if v["kind"] != "crc_check"
]
LINK_VECTORS = protocol.vectors("fishlink")
STREAM_VECTORS = protocol.vectors("fishlink_streams")
SIGNED_VECTORS = [v for v in protocol.vectors("fishlink_signed") if "wire" in v]
WRAP_VECTORS = [v for v in protocol.vectors("fishlink_signed") if "wrapped" in v]
CLASSES = {cls.NAME: cls for cls in fishlink_msgs.MESSAGE_CLASSES}


def _fields(v):
    """A vector's fields as the codecs take them: bytes[N] fields are hex text in the vector files."""
    return fishlink.fields_from_json(v["message"], v["fields"])


def _expected(v):
    e = v["expect"]
    return e["id"], e["instruction"], e["error"], bytes.fromhex(e["params"])


def test_vector_files_cover_what_the_issue_asks_for():
    names = {v["name"] for v in DXL_VECTORS}
    assert len([v for v in DXL_VECTORS if v["source"].startswith("ROBOTIS")]) == 26  # every e-Manual packet
    assert {"backup_id1_restore", "fast_bulk_read_ids_3_7_4"} <= names  # the two errata, corrected
    assert {v["message"] for v in LINK_VECTORS} == set(CLASSES)  # one frame per fishlink message
    both = {m["name"] for m in protocol.fishlink_spec()["messages"] if m["from"] == "both"}
    assert {(v["message"], v["sender"]) for v in LINK_VECTORS if v["message"] in both} == {
        (name, side) for name in both for side in ("HOST", "FISH")}  # and one from each side where both send it
    kinds = {v["name"].removeprefix("fishlink_stream_") for v in STREAM_VECTORS}
    assert {"false_long_header_then_frame", "echo_is_foreign", "impossible_headers"} <= kinds


@pytest.mark.parametrize("v", DXL_VECTORS, ids=lambda v: v["name"])
def test_dxl_vector_host_decode(v):
    wire = bytes.fromhex(v["wire"])
    for decode in (dxl.decode_packet, dxl.parse_packet):
        p = decode(wire)
        assert (p.id, p.instruction, p.error, p.params) == _expected(v)


@pytest.mark.parametrize("v", DXL_VECTORS, ids=lambda v: v["name"])
def test_dxl_vector_host_encode(v):
    dxl_id, inst, error, params = _expected(v)
    wire = bytes.fromhex(v["wire"])
    if v["kind"] == "instruction":
        assert dxl.encode_raw(dxl_id, inst, params) == wire
    elif v["kind"] == "status":
        assert dxl.encode_status(dxl_id, error, params) == wire
    else:
        lens = {
            "fast_sync_read_status": [4, 4, 4],
            "fast_bulk_read_status": [4, 2, 1],
            "xc430_fast_sync_read_reply": [8, 8],
        }[v["name"]]
        blocks = dxl.split_fast_status(dxl.decode_packet(wire), lens)
        assert dxl.encode_fast_status(blocks) == wire


@pytest.mark.parametrize("v", DXL_VECTORS, ids=lambda v: v["name"])
def test_dxl_vector_firmware_on_cpython(v):
    dxl_id, inst, error, params = _expected(v)
    wire = bytes.fromhex(v["wire"])
    rx = FullReceiver()
    for chunk in (len(wire), 1, 3):
        rx.reset()
        found = 0
        for i in range(0, len(wire), chunk):
            rx.feed(wire[i : i + chunk])
            found = found or rx.poll_packet()
        assert found
        assert (rx.id, rx.instruction, rx.error) == (dxl_id, inst, -1 if error is None else error)
        assert bytes(rx.packet[rx.params_start : rx.params_start + rx.params_len]) == params
    enc = FullEncoder(256)
    if v["kind"] == "instruction":
        assert bytes(enc.view(enc.raw(dxl_id, inst, params, len(params)))) == wire
    elif v["kind"] == "status":
        assert bytes(enc.view(enc.status(dxl_id, error, params, len(params)))) == wire


EMANUAL_BUILDS = [
    ("ping_id1", lambda e: e.ping(1), lambda: dxl.encode_ping(1)),
    ("ping_broadcast", lambda e: e.ping(254), lambda: dxl.build_instruction("PING", 254)),
    ("read_id1_present_position", lambda e: e.read(1, 132, 4), lambda: dxl.encode_read(1, 132, 4)),
    ("write_id1_goal_position_512", lambda e: e.write(1, 116, 512, 4), lambda: dxl.encode_write(1, 116, 512, 4)),
    (
        "reg_write_id1_goal_velocity_200",
        lambda e: e.reg_write(1, 104, 200, 4),
        lambda: dxl.build_instruction("REG_WRITE", 1, address=104, data=(200).to_bytes(4, "little")),
    ),
    ("action_id1", lambda e: e.action(1), lambda: dxl.build_instruction("ACTION", 1)),
    ("reboot_id1", lambda e: e.reboot(1), lambda: dxl.build_instruction("REBOOT", 1)),
    (
        "factory_reset_id1_except_id",
        lambda e: e.factory_reset(1, 1),
        lambda: dxl.build_instruction("FACTORY_RESET", 1, option=1),
    ),
    (
        "clear_id1_multiturn",
        lambda e: e.clear(1),
        lambda: dxl.build_instruction("CLEAR", 1, option=1, key=bytes(protocol.dynamixel2_spec()["clear_key"])),
    ),
    (
        "backup_id1_store",
        lambda e: e.backup(1, 1),
        lambda: dxl.build_instruction("CONTROL_TABLE_BACKUP", 1, option=1, key=b"CTRL"),
    ),
    (
        "backup_id1_restore",
        lambda e: e.backup(1, 2),
        lambda: dxl.build_instruction("CONTROL_TABLE_BACKUP", 1, option=2, key=b"CTRL"),
    ),
    (
        "sync_read_ids_1_2_present_position",
        lambda e: e.sync_read(132, 4, [1, 2], 2),
        lambda: dxl.encode_sync_read(132, 4, [1, 2]),
    ),
    (
        "sync_write_goal_position_1_150_2_170",
        lambda e: e.sync_write(116, 4, [1, 2], [150, 170], 2),
        lambda: dxl.encode_sync_write(116, 4, {1: 150, 2: 170}),
    ),
    (
        "fast_sync_read_ids_3_7_4",
        lambda e: e.fast_sync_read(132, 4, [3, 7, 4], 3),
        lambda: dxl.build_instruction("FAST_SYNC_READ", 254, address=132, length=4, ids=[3, 7, 4]),
    ),
    (
        "bulk_read_id1_voltage_id2_temp",
        lambda e: e.bulk_read([1, 2], [144, 146], [2, 1], 2),
        lambda: dxl.build_instruction(
            "BULK_READ", 254, items=[{"id": 1, "address": 144, "length": 2}, {"id": 2, "address": 146, "length": 1}]
        ),
    ),
    (
        "bulk_write_id1_maxvolt_id2_templimit",
        lambda e: e.bulk_write([1, 2], [32, 31], [2, 1], [160, 80], 2),
        lambda: dxl.build_instruction(
            "BULK_WRITE",
            254,
            items=[
                {"id": 1, "address": 32, "length": 2, "data": b"\xa0\0"},
                {"id": 2, "address": 31, "length": 1, "data": b"\x50"},
            ],
        ),
    ),
    (
        "fast_bulk_read_ids_3_7_4",
        lambda e: e.fast_bulk_read([3, 7, 4], [132, 124, 146], [4, 2, 1], 3),
        lambda: dxl.build_instruction(
            "FAST_BULK_READ",
            254,
            items=[
                {"id": 3, "address": 132, "length": 4},
                {"id": 7, "address": 124, "length": 2},
                {"id": 4, "address": 146, "length": 1},
            ],
        ),
    ),
]


@pytest.mark.parametrize("name,firmware_build,host_build", EMANUAL_BUILDS, ids=[b[0] for b in EMANUAL_BUILDS])
def test_emanual_packets_from_the_instruction_builders(name, firmware_build, host_build):
    wire = bytes.fromhex(next(v["wire"] for v in DXL_VECTORS if v["name"] == name))
    enc = FullEncoder()
    assert bytes(enc.view(firmware_build(enc))) == wire
    assert host_build() == wire


def test_emanual_status_meanings():
    by_name = {v["name"]: bytes.fromhex(v["wire"]) for v in DXL_VECTORS}
    ping = dxl.decode_packet(by_name["ping_id1_status"])
    assert int.from_bytes(ping.params[:2], "little") == 1030 and ping.params[2] == 38
    bulk = dxl.decode_packet(by_name["bulk_read_id1_status"])
    assert int.from_bytes(bulk.params, "little") == 119  # 11.9 V
    fast = dxl.split_fast_status(dxl.decode_packet(by_name["fast_sync_read_status"]), [4, 4, 4])
    assert [(i, int.from_bytes(d, "little")) for _, i, d in fast] == [(3, 166), (7, 2079), (4, 1023)]
    rx = FullReceiver()
    rx.feed(by_name["fast_bulk_read_status"])
    assert rx.poll_packet() and rx.fast_blocks_ok([4, 2, 1], 3)
    assert not rx.fast_blocks_ok([4, 4, 4], 3)


@pytest.mark.parametrize("name", ["backup_id1_restore", "fast_bulk_read_ids_3_7_4"])
def test_emanual_errata_printed_crc_is_rejected(name):
    v = next(v for v in DXL_VECTORS if v["name"] == name)
    printed = bytes.fromhex(v["hex"])
    assert printed != bytes.fromhex(v["wire"])
    with pytest.raises(dxl.CrcError):
        dxl.decode_packet(printed)
    rx = FullReceiver()
    rx.feed(printed)
    assert rx.poll_packet(idle=True) == 0 and rx.crc_errors == 1
    stream = dxl.stream_decoder()
    assert stream.feed(printed) + stream.flush() == [] and stream.counters.crc_errors == 1


@pytest.mark.parametrize("v", LINK_VECTORS, ids=lambda v: v["name"])
def test_fishlink_vector_host(v):
    wire = bytes.fromhex(v["wire"])
    assert fishlink.encode(v["message"], seq=v["seq"], sender=v["sender"], **_fields(v)) == wire
    for decode in (fishlink.decode_frame, fishlink.parse_frame):
        msg = decode(wire)
        assert (msg.name, msg.seq, msg.sender, dict(msg.fields)) == (v["message"], v["seq"], v["sender"], _fields(v))
        assert msg.auth == "UNSIGNED"
    other = fishlink.LinkStream(sender="HOST" if v["sender"] == "FISH" else "FISH")
    assert other.feed(wire) == [] and other.foreign == 1


@pytest.mark.parametrize("v", LINK_VECTORS, ids=lambda v: v["name"])
def test_fishlink_vector_firmware_on_cpython(v):
    wire = bytes.fromhex(v["wire"])
    cls = CLASSES[v["message"]]
    from_fish = v["sender"] == "FISH"
    rx = LinkReceiver(from_fish)
    for i in range(len(wire)):
        rx.feed(wire, 1, i)
        mid = rx.poll_message()
    assert mid == cls.MSG_ID and rx.seq == v["seq"]
    msg = rx.decode_into(cls())
    for key, value in _fields(v).items():
        assert get_field(msg, key) == value, key
    enc = LinkEncoder(from_fish)
    enc.seq = v["seq"]
    msg = cls()
    for key, value in _fields(v).items():
        set_field(msg, key, value)
    assert bytes(enc.encode(msg)) == wire


@pytest.mark.parametrize("step", [1, 4, 1000])
@pytest.mark.parametrize("v", STREAM_VECTORS, ids=lambda v: v["name"])
def test_fishlink_stream_vectors_in_both_codecs(v, step):
    stream = bytes.fromhex(v["stream"])
    want = [(e["message"], e["seq"]) for e in v["expect"]]
    host = fishlink.LinkStream(sender=v["receiver"])
    got = [(m.name, m.seq) for i in range(0, len(stream), step) for m in host.feed(stream[i : i + step])]
    assert got == want and host.foreign == v["foreign"]
    rx = LinkReceiver(v["receiver"] == "FISH")
    got = []
    for i in range(0, len(stream), step):
        rx.feed(stream[i : i + step])
        mid = rx.poll_message()
        while mid >= 0:
            got.append((fishlink.MESSAGES_BY_ID[mid]["name"], rx.seq))
            mid = rx.poll_message()
    assert got == want and rx.foreign == v["foreign"]


@pytest.mark.parametrize("v", SIGNED_VECTORS, ids=lambda v: v["name"])
def test_signed_vector_host(v):
    """The host's verdict on a signed frame: its own signature check, then the replay check of a LinkStream that
    already accepted `prior`."""
    wire = bytes.fromhex(v["wire"])
    key = bytes.fromhex(v["key"])
    stream = fishlink.LinkStream(sender=v["receiver"], key=key,
                                 last_timestamps={int(k): t for k, t in v["prior"].items()})
    (msg,) = stream.feed(wire)
    assert (msg.name, msg.seq, msg.auth, msg.link_id, msg.timestamp) == (
        v["message"], v["seq"], v["auth"], v["link_id"], v["timestamp"])
    # without a key a signed frame decodes, unchecked
    assert fishlink.decode_frame(wire).auth == ("UNSIGNED" if v["link_id"] is None else "SIGNED")
    if v["auth"] == "VERIFIED" and not v["prior"]:
        # and the host signer makes the same bytes from the unsigned message
        signer = fishlink.Signer(key, v["link_id"])
        again = fishlink.encode(msg.name, seq=msg.seq, sender=v["receiver"], signer=signer, timestamp=v["timestamp"],
                                **msg.fields)
        assert again == wire


@pytest.mark.parametrize("v", WRAP_VECTORS, ids=lambda v: v["name"])
def test_key_wrap_vector_host(v):
    wrapped = fishlink.wrap_key(bytes.fromhex(v["old_key"]), bytes.fromhex(v["new_key"]), v["link_id"],
                                v["timestamp"])
    assert wrapped == bytes.fromhex(v["wrapped"])


def test_every_vector_under_the_micropython_unix_port():
    proc = run_micropython("-m", "firmware_py.selftest_vectors", str(VECTOR_DIR))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.strip().splitlines()[-1].endswith(" checked, 0 failed")
    checked = int(proc.stdout.split("vectors:")[1].split()[0])
    assert checked >= 180


def test_selftest_script_also_runs_on_cpython():
    proc = run_cpython("-m", "firmware_py.selftest_vectors", str(VECTOR_DIR))
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_framing_and_the_heading_controller_allocate_nothing_under_heap_lock():
    proc = run_micropython("-m", "firmware_py.selftest_heap", heapsize="256K")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "and a heading sample, 0 allocations" in proc.stdout


def test_heap_lock_check_detects_an_allocation(tmp_path):
    """The heap_lock check can fail: the same harness with an allocating call in the loop raises."""
    script = tmp_path / "alloc.py"
    script.write_text(
        "import micropython\n"
        "from firmware_py.dxl2 import InstructionEncoder\n"
        "def run(enc):\n"
        "    n = enc.ping(1)\n"
        "    return bytes(enc.buf[:n])\n"  # a slice and a bytes object: allocations
        "enc = InstructionEncoder()\n"
        "run(enc)\n"
        "micropython.heap_lock()\n"
        "try:\n"
        "    run(enc)\n"
        "    print('no allocation seen')\n"
        "except MemoryError:\n"
        "    print('MemoryError')\n"
        "micropython.heap_unlock()\n"
    )
    proc = run_micropython(str(script))
    assert "MemoryError" in proc.stdout, proc.stdout + proc.stderr




def test_fishlink_decoder_falls_back_for_names_that_cannot_be_attributes():
    """Field names the attribute path cannot store (a keyword, a leading "__", which a class body would mangle)
    decode through the dict display, with the same result; and two decoded messages never share a fields dict."""
    spec = fishlink.MESSAGES["PARAM_SET"]
    wire = fishlink.encode("PARAM_SET", seq=9, token=3, name="LOOP_HZ", value_milli=-7000, sender="HOST")
    values = list(fishlink.decode_frame(wire).fields.values())
    for names in (("token", "index", "from", "value_milli"), ("token", "__index", "name", "value_milli")):
        renamed = dict(spec, field_list=[dict(f, name=new) for f, new in zip(spec["field_list"], names, strict=True)])
        decoded = fishlink._compiled_decoder(renamed)(wire, 0)
        assert (decoded.name, decoded.seq, decoded.sender, decoded.fields) == (
            "PARAM_SET", 9, "HOST", dict(zip(names, values, strict=True)))
        bad = bytearray(wire)
        bad[-1] ^= 1
        with pytest.raises(fishlink.CrcMismatchError):
            fishlink._compiled_decoder(renamed)(bad, 0)
    one, two = fishlink.decode_frame(wire), fishlink.decode_frame(wire)
    one.fields["value_milli"] = 1
    one.fields["added"] = 2
    assert two.fields == fishlink.parse_frame(wire).fields and "added" not in fishlink.decode_frame(wire).fields
