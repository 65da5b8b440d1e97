"""Every golden vector (`protocol/vectors/`) through the CPython codecs: decode each frame and build it again.
The firmware's codecs have their own runner (firmware_py/selftest_vectors.py, under MicroPython too);
`crankfish protocol check` runs both."""

from __future__ import annotations

import protocol
from protocol import dxl, fishlink

DXL_FILES = ("dxl_emanual", "dxl_stuffing", "dxl_xc430")


def host_vector_check() -> tuple[int, int]:
    """(checked, failed) over every vector file."""
    checked = failed = 0
    for name in DXL_FILES:
        for v in protocol.vectors(name):
            if v["kind"] == "crc_check":
                continue
            checked += 1
            wire = bytes.fromhex(v["wire"])
            e = v["expect"]
            p = dxl.decode_packet(wire)
            if (p.id, p.instruction, p.error, p.params.hex(" ").upper()) != (e["id"], e["instruction"], e["error"],
                                                                             e["params"]):
                failed += 1
    for v in protocol.vectors("fishlink"):
        checked += 1
        fields = fishlink.fields_from_json(v["message"], v["fields"])
        msg = fishlink.decode_frame(bytes.fromhex(v["wire"]))
        frame = fishlink.encode(v["message"], seq=v["seq"], sender=v["sender"], **fields)
        if dict(msg.fields) != fields or msg.sender != v["sender"] or frame.hex(" ").upper() != v["wire"]:
            failed += 1
    for v in protocol.vectors("fishlink_signed"):
        checked += 1
        if "wrapped" in v:
            got = fishlink.wrap_key(bytes.fromhex(v["old_key"]), bytes.fromhex(v["new_key"]), v["link_id"],
                                    v["timestamp"])
            failed += got.hex(" ").upper() != v["wrapped"]
            continue
        stream = fishlink.LinkStream(sender=v["receiver"], key=bytes.fromhex(v["key"]),
                                     last_timestamps={int(k): t for k, t in v["prior"].items()})
        msgs = stream.feed(bytes.fromhex(v["wire"]))
        failed += [(m.name, m.auth, m.timestamp) for m in msgs] != [(v["message"], v["auth"], v["timestamp"])]
    for v in protocol.vectors("fishlink_streams"):
        checked += 1
        stream = fishlink.LinkStream(sender=v["receiver"])
        got = [{"message": m.name, "seq": m.seq} for m in stream.feed(bytes.fromhex(v["stream"]))]
        if got != v["expect"] or stream.foreign != v["foreign"]:
            failed += 1
    return checked, failed
