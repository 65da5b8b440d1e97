"""Interop with DynamixelSDK 4.1.0, the reference peer: its packets decode in both our codecs, and our
status packets are accepted by its parser (through an in-memory port, and once over a real pty)."""

from __future__ import annotations

import os
import select
import struct
import threading
import tty

import pytest
from dynamixel_sdk import (
    COMM_SUCCESS,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

import protocol
from firmware_py.dxl2_full import FullEncoder, FullReceiver
from protocol import dxl

from .helpers import MemoryPort

pytestmark = pytest.mark.wall_clock  # wall-clock timing or many processes: one at a time (tests/conftest.py)

PH = PacketHandler(2.0)


def _both_decode(raw: bytes) -> dxl.Packet:
    host = dxl.decode_packet(raw)
    rx = FullReceiver()
    rx.feed(raw)
    m = rx.poll_packet()
    assert m, "firmware receiver found no packet"
    assert (rx.id, rx.instruction, bytes(rx.packet[rx.params_start : m])) == (host.id, host.instruction, host.params)
    return host


def test_sdk_instruction_packets_decode_in_both_codecs():
    port = MemoryPort()
    PH.ping(port, 1)
    PH.read4ByteTxRx(port, 1, 132)
    PH.read2ByteTxRx(port, 2, 126)
    PH.read1ByteTxRx(port, 1, 146)
    PH.write1ByteTxOnly(port, 1, 64, 1)
    PH.write2ByteTxOnly(port, 2, 100, (-300) & 0xFFFF)
    PH.write4ByteTxOnly(port, 1, 104, (-200) & 0xFFFFFFFF)
    PH.regWriteTxOnly(port, 1, 116, 4, [0, 8, 0, 0])
    PH.action(port, 1)
    PH.reboot(port, 2)
    PH.factoryReset(port, 1, 0x02)
    PH.clearMultiTurn(port, 1)
    sw = GroupSyncWrite(port, PH, 104, 4)
    sw.addParam(1, list(struct.pack("<i", 50)))
    sw.addParam(2, list(struct.pack("<i", -50)))
    sw.txPacket()
    sr = GroupSyncRead(port, PH, 128, 8)
    sr.addParam(1)
    sr.addParam(2)
    assert sr.txPacket() == COMM_SUCCESS
    port.is_using = False  # the SDK keeps the port busy until it has read the replies
    assert sr.fastSyncReadTxPacket() == COMM_SUCCESS
    port.is_using = False
    br = GroupBulkRead(port, PH)
    br.addParam(1, 144, 2)
    br.addParam(2, 146, 1)
    assert br.txPacket() == COMM_SUCCESS
    port.is_using = False
    bw = GroupBulkWrite(port, PH)
    bw.addParam(1, 32, 2, [160, 0])
    bw.addParam(2, 31, 1, [80])
    bw.txPacket()
    decoded = [_both_decode(raw) for raw in port.written]
    names = [p.instruction_name for p in decoded]
    assert names == [
        "PING",
        "READ",
        "READ",
        "READ",
        "WRITE",
        "WRITE",
        "WRITE",
        "REG_WRITE",
        "ACTION",
        "REBOOT",
        "FACTORY_RESET",
        "CLEAR",
        "SYNC_WRITE",
        "SYNC_READ",
        "FAST_SYNC_READ",
        "BULK_READ",
        "BULK_WRITE",
    ]
    assert decoded[1].fields() == {"address": 132, "length": 4}
    assert decoded[6].params == struct.pack("<Hi", 104, -200)
    items = decoded[12].fields()["items"]
    assert [(i.id, struct.unpack("<i", i.data)[0]) for i in items] == [(1, 50), (2, -50)]
    assert list(decoded[14].fields()["ids"]) == [1, 2]
    assert [(i.id, i.address, i.length) for i in decoded[15].fields()["items"]] == [(1, 144, 2), (2, 146, 1)]
    assert [(i.id, i.address, i.data) for i in decoded[16].fields()["items"]] == [(1, 32, b"\xa0\0"), (2, 31, b"\x50")]


def _status_encoders():
    def firmware(dxl_id, error, data):
        enc = FullEncoder()
        return bytes(enc.view(enc.status(dxl_id, error, data, len(data))))

    return [("host", dxl.encode_status), ("firmware", firmware)]


@pytest.mark.parametrize("who,encode_status", _status_encoders())
def test_sdk_accepts_our_status_packets(who, encode_status):
    port = MemoryPort(encode_status(1, 0, struct.pack("<HB", 1070, 52)))
    model, result, error = PH.ping(port, 1)
    assert (model, result, error) == (1070, COMM_SUCCESS, 0)

    port = MemoryPort(encode_status(1, 0, struct.pack("<i", -4096)))
    value, result, error = PH.read4ByteTxRx(port, 1, 132)
    assert result == COMM_SUCCESS and struct.unpack("<i", struct.pack("<I", value))[0] == -4096

    # a status that needs stuffing: Present Load -1, Present Velocity -3
    port = MemoryPort(encode_status(1, 0, struct.pack("<hi", -1, -3)))
    data, result, error = PH.readTxRx(port, 1, 126, 6)
    assert result == COMM_SUCCESS and struct.unpack("<hi", bytes(data)) == (-1, -3)

    # error byte and alert bit reach the SDK
    port = MemoryPort(encode_status(1, 0x80 | 7, b""))
    result, error = PH.write1ByteTxRx(port, 1, 11, 1)
    assert result == COMM_SUCCESS and error == 0x87

    # sync read: one status per servo, in order
    port = MemoryPort(
        encode_status(1, 0, struct.pack("<ii", 100, 2048)) + encode_status(2, 0, struct.pack("<ii", -100, 4095))
    )
    sr = GroupSyncRead(port, PH, 128, 8)
    sr.addParam(1)
    sr.addParam(2)
    assert sr.txRxPacket() == COMM_SUCCESS
    assert [sr.getData(i, 132, 4) for i in (1, 2)] == [2048, 4095]
    assert struct.unpack("<i", struct.pack("<I", sr.getData(2, 128, 4)))[0] == -100

    # bulk read
    port = MemoryPort(encode_status(1, 0, struct.pack("<H", 119)) + encode_status(2, 0, bytes((36,))))
    br = GroupBulkRead(port, PH)
    br.addParam(1, 144, 2)
    br.addParam(2, 146, 1)
    assert br.txRxPacket() == COMM_SUCCESS
    assert (br.getData(1, 144, 2), br.getData(2, 146, 1)) == (119, 36)


def test_sdk_accepts_our_fast_sync_read_reply():
    reply = dxl.encode_fast_status([(0, 1, struct.pack("<ii", 100, 2048)), (0, 2, struct.pack("<ii", -1, -3))])
    port = MemoryPort(reply)
    sr = GroupSyncRead(port, PH, 128, 8)
    sr.addParam(1)
    sr.addParam(2)
    assert sr.fastSyncRead() == COMM_SUCCESS
    assert sr.getData(1, 132, 4) == 2048
    assert struct.unpack("<i", struct.pack("<I", sr.getData(2, 132, 4)))[0] == -3


def test_sdk_does_not_stuff_what_it_sends():
    """SDK quirk (protocol/README.md): txPacket() drops addStuffing()'s result. We parse by LENGTH and check
    the CRC over the raw bytes, so FF FF FD 00 in its data still decodes; FF FF FD FD loses one FD, as on a
    real servo."""
    for v in protocol.vectors("dxl_stuffing"):
        if "sdk_tx" not in v:
            continue
        sdk_tx = bytes.fromhex(v["sdk_tx"])
        params = bytes.fromhex(v["expect"]["params"])
        assert sdk_tx != bytes.fromhex(v["wire"])
        port = MemoryPort()
        PH.txPacket(port, list(sdk_tx[:-2]) + [0, 0])
        assert port.written[0] == sdk_tx
        got = _both_decode(sdk_tx).params
        if b"\xff\xff\xfd\xfd" in params:
            assert got != params and len(got) == len(params) - params.count(b"\xff\xff\xfd\xfd")
        else:
            assert got == params


def test_sdk_remove_stuffing_loses_a_byte_where_ours_does_not():
    v = next(v for v in protocol.vectors("dxl_stuffing") if v["name"].endswith("sdk_unstuff_lossy"))
    wire = bytes.fromhex(v["wire"])
    params = bytes.fromhex(v["expect"]["params"])
    sdk = PH.removeStuffing(list(wire))
    sdk_params = bytes(sdk[8 : 7 + (sdk[5] | sdk[6] << 8) - 2])
    assert sdk_params != params  # the SDK's removeStuffing is lossy here
    assert _both_decode(wire).params == params


def test_sdk_ping_over_a_real_pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    link = os.ttyname(slave)
    stop = threading.Event()

    def servo():
        stream = dxl.stream_decoder()
        while not stop.is_set():
            ready, _, _ = select.select([master], [], [], 0.05)
            if not ready:
                continue
            for p in stream.feed(os.read(master, 256)):
                if p.instruction == dxl.INSTRUCTIONS["PING"] and p.id == 1:
                    os.write(master, dxl.encode_status(1, 0, struct.pack("<HB", 1070, 52)))

    thread = threading.Thread(target=servo, daemon=True)
    thread.start()
    port = PortHandler(link)
    try:
        assert port.openPort() and port.setBaudRate(1_000_000)
        model, result, error = PH.ping(port, 1)
        assert (model, result, error) == (1070, COMM_SUCCESS, 0)
        model, result, _ = PH.ping(port, 2)  # nobody answers: the SDK times out cleanly
        assert result != COMM_SUCCESS
    finally:
        port.closePort()
        stop.set()
        thread.join(timeout=2)
        os.close(master)
        os.close(slave)
    assert not thread.is_alive()
