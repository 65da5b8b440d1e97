"""The crankfish protocol specs, as data, and the few values derived from them.

`protocol/` is the single source of truth: `dynamixel2.json` (the DYNAMIXEL Protocol 2.0 subset and the
XC430-T150BB-T control table), `fishlink.json` (the host link) and the golden vectors in `vectors/`.
The firmware's constant tables are generated from these files (`python -m protocol.codegen`); the host
builds its `construct` structures from them at import time. This module only loads and derives: it has
its own bitwise CRC so that the derived constants do not depend on either implementation.
"""

from __future__ import annotations

import json
import re
import zlib
from functools import cache
from importlib import resources
from typing import Any

__all__ = [
    "dynamixel2_spec",
    "fishlink_spec",
    "vectors",
    "crc16_buypass",
    "FIELD_TYPES",
    "parse_field_type",
    "spec_text",
]

# wire type -> (size in bytes, signed, struct code)
FIELD_TYPES: dict[str, tuple[int, bool, str]] = {
    "u8": (1, False, "B"),
    "i8": (1, True, "b"),
    "u16": (2, False, "H"),
    "i16": (2, True, "h"),
    "u32": (4, False, "I"),
    "i32": (4, True, "i"),
}

_ARRAY_RE = re.compile(r"^(char|bytes)\[(\d+)\]$")


def crc16_buypass(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0, unreflected): the DYNAMIXEL 2.0 and fishlink CRC, bit by bit."""
    for byte in bytes(data):
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def parse_field_type(type_name: str) -> tuple[str, int]:
    """Return (base, size): ('u16', 2), ('char', N) for 'char[N]' (text) or ('bytes', N) for 'bytes[N]' (raw
    bytes). Raises ValueError on unknown types."""
    if type_name in FIELD_TYPES:
        return type_name, FIELD_TYPES[type_name][0]
    match = _ARRAY_RE.match(type_name)
    if match and 0 < int(match.group(2)) <= 255:
        return match.group(1), int(match.group(2))
    raise ValueError(f"unknown field type {type_name!r}")


def spec_text(name: str) -> str:
    """The raw text of a spec file shipped with the package (e.g. 'fishlink.json')."""
    return resources.files(__package__).joinpath(name).read_text(encoding="utf-8")


@cache
def dynamixel2_spec() -> dict[str, Any]:
    """The DYNAMIXEL 2.0 spec, with `instruction_codes`, `error_codes` and `items` (name -> item) added."""
    spec = json.loads(spec_text("dynamixel2.json"))
    spec["instruction_codes"] = {i["name"]: i["code"] for i in spec["instructions"]}
    spec["error_codes"] = {e["name"]: e["code"] for e in spec["errors"]}
    items = {}
    for item in spec["control_table"]:
        item.setdefault("signed", False)
        item.setdefault("unit", "")
        item.setdefault("scale", 1)
        items[item["name"]] = item
    spec["items"] = items
    return spec


def _message_crc_extra(message: dict[str, Any]) -> int:
    text = message["name"] + "".join(f" {ftype} {fname}" for fname, ftype, *_ in message["fields"])
    crc = crc16_buypass(text.encode("ascii"))
    return (crc & 0xFF) ^ (crc >> 8)


@cache
def fishlink_spec() -> dict[str, Any]:
    """The fishlink spec with derived values: per message `crc_extra`, `payload_size`, `struct_format`,
    `field_list` (dicts) and `senders` (the FRAME_FLAG FROM_FISH values it may carry: (0,), (1,) or (0, 1)),
    plus `by_id`, `by_name`, `spec_hash` and `version_text`."""
    spec = json.loads(spec_text("fishlink.json"))
    major, minor = spec["version"]
    by_id: dict[int, dict[str, Any]] = {}
    by_name: dict[str, dict[str, Any]] = {}
    for message in spec["messages"]:
        fields = []
        fmt = "<"
        size = 0
        for fname, ftype, unit, doc in message["fields"]:
            base, fsize = parse_field_type(ftype)
            fmt += f"{fsize}s" if base in ("char", "bytes") else FIELD_TYPES[base][2]
            fields.append(
                {"name": fname, "type": ftype, "base": base, "size": fsize, "offset": size, "unit": unit, "doc": doc}
            )
            size += fsize
        if size > spec["framing"]["max_payload"]:
            raise ValueError(f"message {message['name']} payload is {size} bytes, over the maximum")
        if message["from"] not in ("host", "fish", "both"):
            raise ValueError(f"message {message['name']}: 'from' must be host, fish or both")
        if message["id"] in by_id or message["name"] in by_name:
            raise ValueError(f"duplicate message {message['id']} {message['name']}")
        message["field_list"] = fields
        message["payload_size"] = size
        message["struct_format"] = fmt
        message["crc_extra"] = _message_crc_extra(message)
        message["senders"] = {"host": (0,), "fish": (1,), "both": (0, 1)}[message["from"]]
        by_id[message["id"]] = message
        by_name[message["name"]] = message
    spec["by_id"] = by_id
    spec["by_name"] = by_name
    text = f"fishlink {major}.{minor}"
    for mid in sorted(by_id):
        text += f";{mid} {by_id[mid]['name']} {by_id[mid]['crc_extra']} {by_id[mid]['from']}"
    for ename in sorted(spec["enums"]):
        members = ",".join(f"{k}={v}" for k, v in spec["enums"][ename].items())
        text += f";{ename} {members}"
    sig = spec["framing"]["signature"]
    text += f";SIGNATURE {sig['layout']} {sig['mac']} " + ",".join(f"{n} {t}" for n, t in sig["fields"])
    spec["spec_hash"] = zlib.crc32(text.encode("ascii")) & 0xFFFFFFFF
    spec["version_text"] = f"{major}.{minor}"
    return spec


def vectors(name: str) -> list[dict[str, Any]]:
    """Golden vectors from `protocol/vectors/NAME.json`."""
    text = resources.files(__package__).joinpath("vectors", f"{name}.json").read_text(encoding="utf-8")
    return json.loads(text)
