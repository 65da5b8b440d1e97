"""crankfish protocol: spec info, frame decoding, every golden vector through every implementation."""

from __future__ import annotations

import json

import click

import protocol
from hil_sim import firmware
from host_sdk.cli.base import CliError, cli
from protocol import dxl, fishlink, selfcheck


@cli.group("protocol")
def protocol_group() -> None:
    """The wire protocols: spec info, frame decoding, golden-vector checks."""


@protocol_group.command("info")
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
def protocol_info(as_json: bool) -> None:
    """Spec versions, the fishlink spec hash and the message table."""
    spec = protocol.fishlink_spec()
    info = {
        "fishlink_version": spec["version_text"],
        "fishlink_spec_hash": f"0x{spec['spec_hash']:08X}",
        "dynamixel2_spec_version": protocol.dynamixel2_spec()["version"],
        "messages": {
            m["name"]: {"id": m["id"], "payload_bytes": m["payload_size"], "crc_extra": m["crc_extra"]}
            for m in spec["messages"]
        },
    }
    if as_json:
        click.echo(json.dumps(info, indent=1))
        return
    click.echo(f"fishlink {info['fishlink_version']}  spec hash {info['fishlink_spec_hash']}")
    click.echo(f"DYNAMIXEL 2.0 spec {info['dynamixel2_spec_version']} (XC430-T150BB-T control table)")
    click.echo(f"{'id':>3}  {'message':<16} {'bytes':>5}  crc_extra")
    for name, m in info["messages"].items():
        click.echo(f"{m['id']:>3}  {name:<16} {m['payload_bytes']:>5}  {m['crc_extra']:>9}")


def _parse_hex(text: str) -> bytes:
    try:
        return bytes.fromhex(text.replace(":", " "))
    except ValueError:
        raise CliError(f"not a hex string: {text!r}") from None


@protocol_group.command("decode")
@click.argument("hex_bytes", nargs=-1, required=True)
def protocol_decode(hex_bytes: tuple[str, ...]) -> None:
    """Decode DYNAMIXEL 2.0 and fishlink frames found in HEX_BYTES (e.g. 'FF FF FD 00 01 03 00 01 19 4E')."""
    data = _parse_hex(" ".join(hex_bytes))
    dxl_stream = dxl.stream_decoder()
    link_stream = fishlink.LinkStream(sender=None)
    found = 0
    for packet in dxl_stream.feed(data) + dxl_stream.flush():
        found += 1
        line = f"DXL  id={packet.id} {packet.instruction_name}"
        if packet.is_status:
            line += f" error={packet.error_name}{' ALERT' if packet.alert else ''}"
        click.echo(f"{line} params={packet.params.hex(' ')}")
    for msg in link_stream.feed(data) + link_stream.flush():
        found += 1
        click.echo(f"LINK seq={msg.seq} {msg.name} {dict(msg.fields)} from the {msg.sender.lower()}")
    if not found:
        raise CliError(f"no valid frame in {len(data)} bytes")


@protocol_group.command("check")
def protocol_check() -> None:
    """Run every golden vector through the host codecs and the firmware codecs (MicroPython and CPython)."""
    checked, failed = selfcheck.host_vector_check()
    click.echo(f"host (CPython, construct + crcmod): {checked} vectors, {failed} failed")
    ok = failed == 0
    for runtime in firmware.RUNTIMES:
        try:
            passed, line = firmware.check_vectors(runtime)
        except firmware.FirmwareToolMissingError as exc:
            raise CliError(str(exc)) from None
        click.echo(f"firmware ({runtime}): {line}")
        ok = ok and passed
    if not ok:
        raise CliError("golden vectors failed")
