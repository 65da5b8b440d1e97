"""The specs in protocol/ are consistent, and the generated firmware tables are up to date."""

from __future__ import annotations

import random

import crcmod.predefined

import protocol
from firmware_py import framing
from firmware_py.gen import dxl_consts, fishlink_msgs
from firmware_py.msgfields import fields as field_names
from protocol import codegen


def test_generated_files_are_up_to_date():
    for path, text in codegen.outputs().items():
        assert path.read_text(encoding="utf-8") == text, f"{path.name} is stale: run python -m protocol.codegen"


def test_codegen_check_mode_detects_a_stale_file(tmp_path, monkeypatch):
    monkeypatch.setattr(codegen, "GEN_DIR", tmp_path)
    assert codegen.main(["--check"]) == 1  # nothing generated there yet
    assert codegen.main([]) == 0
    assert codegen.main(["--check"]) == 0
    (tmp_path / "dxl_consts.py").write_text("# edited by hand\n")
    assert codegen.main(["--check"]) == 1


def test_the_message_tables_long_names_are_interned_not_strings_on_the_heap():
    # gen/__init__ names every fishlink field and message name over ten characters, so that fishlink_msgs' SLOTS
    # and NAMEs load as interned names: an interned string is an immediate object (id() not 8-byte aligned), a
    # string on the heap is an address; a string made at run time is the control. From source (a board compiling
    # the .py files) and from the .mpy files the SIL and `crankfish flash --mpy` use.

    from hil_sim import firmware

    from .helpers import run_micropython

    script = (
        "from firmware_py.gen import fishlink_msgs as fl\n"
        "names = [n for c in fl.MESSAGE_CLASSES for n in c.SLOTS + (c.NAME,) if len(n) > 10]\n"
        "made = ''.join(['spec_version', '_major_x'])\n"
        "print(len(names), sum(1 for n in names if id(n) & 7 == 0), id(made) & 7 == 0)\n"
    )
    for proc in (run_micropython("-c", script), firmware.run("micropython", ["-c", script])):
        assert proc.returncode == 0, proc.stderr
        long_names, on_heap, control_on_heap = proc.stdout.split()
        assert int(long_names) >= 40 and on_heap == "0" and control_on_heap == "True"


def test_no_string_constant_of_the_firmware_is_a_str_object_on_the_heap(tmp_path):
    # Importing firmware_py interns gen/texts (every string constant over ten characters, and every string in a
    # constant tuple, of boot and the modules it loads), then drops that module: each such constant then loads as
    # an interned name (an immediate object: id() not 8-byte aligned), not a str object on the heap (an
    # address). After boot's preload, no string in a module's names, a class's attributes or a tuple or dict they
    # hold is on the heap, but a package's __path__ (made by the importer). From the .mpy files the SIL runs.
    from hil_sim import firmware

    script = (
        "import sys\n"
        "from firmware_py import boot\n"
        "boot.preload()\n"
        "seen = {}\n"
        "bad = []\n"
        "def walk(o, path, depth):\n"
        "    if depth > 5 or id(o) in seen:\n"
        "        return\n"
        "    seen[id(o)] = 1\n"
        "    t = type(o)\n"
        "    if t is str:\n"
        "        if id(o) & 7 == 0:\n"
        "            bad.append(path + '=' + repr(o))\n"
        "    elif t is tuple or t is list:\n"
        "        for k in range(len(o)):\n"
        "            walk(o[k], path + '[' + str(k) + ']', depth + 1)\n"
        "    elif t is dict:\n"
        "        for k in o:\n"
        "            walk(k, path + '{}', depth + 1)\n"
        "            walk(o[k], path + '.' + str(k), depth + 1)\n"
        "    elif t is type:\n"
        "        walk(o.__dict__, path, depth + 1)\n"
        "for name in sorted(sys.modules):\n"
        "    if name.startswith('firmware_py'):\n"
        "        d = dict(sys.modules[name].__dict__)\n"
        "        d.pop('__path__', None)\n"
        "        walk(d, name, 0)\n"
        "print(len(seen), 'firmware_py.gen.texts' in sys.modules)\n"
        "print('\\n'.join(bad))\n"
    )
    proc = firmware.run("micropython", ["-c", script])
    assert proc.returncode == 0, proc.stderr
    first, *bad = proc.stdout.strip().splitlines()
    walked, kept = first.split()
    assert int(walked) > 1000 and kept == "False"  # the walk went through the modules; gen/texts let go
    assert not bad, bad  # each of these took 64 bytes or more of heap: python -m protocol.codegen

    # the control: MicroPython's own behaviour that this relies on. A constant tuple's strings (a short one too)
    # are str objects on the heap, unless equal names were interned before the module loaded.
    import subprocess

    from protocol.toolchain import find_tool

    for name in ("probe_a", "probe_b"):
        (tmp_path / f"{name}.py").write_text("T = ('zq_idle', 'zq_symmetric_swim')\n")
        subprocess.run([find_tool("mpy-cross"), f"{name}.py"], cwd=tmp_path, check=True, timeout=60)
        (tmp_path / f"{name}.py").unlink()
    control = ("import probe_a\n"  # (the names made at run time: a name in this script is interned as it compiles)
               "hasattr(None, 'zq_' + 'idle')\n"
               "hasattr(None, 'zq_' + 'symmetric_swim')\n"
               "import probe_b\n"
               "print([id(s) & 7 == 0 for s in probe_a.T + probe_b.T])\n")
    proc = subprocess.run([find_tool("micropython"), "-c", control], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path, env={**__import__("os").environ, "MICROPYPATH": str(tmp_path)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[True, True, False, False]"


def test_crc_check_value_in_every_implementation():
    check = protocol.dynamixel2_spec()["crc"]["check_123456789"]
    data = b"123456789"
    assert check == 0xFEE8
    assert protocol.crc16_buypass(data) == check
    assert crcmod.predefined.mkPredefinedCrcFun("crc-16-buypass")(data) == check
    assert framing.crc16(bytearray(data), 0, len(data), 0) == check


def test_firmware_crc_table_matches_crcmod_on_random_data():
    crc = crcmod.predefined.mkPredefinedCrcFun("crc-16-buypass")
    rng = random.Random(1)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
        assert framing.crc16(data, 0, len(data), 0) == crc(data) == protocol.crc16_buypass(data)


def test_control_table_items_are_consistent():
    spec = protocol.dynamixel2_spec()
    items = sorted(spec["control_table"], key=lambda i: i["address"])
    end = 0
    for item in items:
        assert item["size"] in (1, 2, 4), item["name"]
        assert item["address"] >= end, f"{item['name']} overlaps the previous item"
        end = item["address"] + item["size"]
        assert item["access"] in ("R", "RW")
        assert item["area"] == ("EEPROM" if item["address"] < 64 else "RAM")
        if "min" in item and "max" in item:
            assert item["min"] <= item["default"] <= item["max"] or "limit" in item, item["name"]
        # the firmware's table holds only what it uses (each name is heap on a board); what it holds is right
        assert getattr(dxl_consts, f"ADDR_{item['name']}", item["address"]) == item["address"]
        assert getattr(dxl_consts, f"SIZE_{item['name']}", item["size"]) == item["size"]
    assert spec["items"]["MODEL_NUMBER"]["default"] == 1070 == dxl_consts.MODEL_NUMBER
    assert spec["items"]["PRESENT_LOAD"]["address"] == 126  # the XC430 has no Present Current


def test_the_firmware_constants_are_the_ones_it_uses():
    """Every generated DYNAMIXEL name is used by a firmware module (and every one a module imports exists: the
    imports would fail); the firmware reads the cyclic items it maps, so those are there."""
    from protocol.codegen import firmware_names

    names = {n for n in vars(dxl_consts) if n.isupper()}
    assert names - {"CRC16_TABLE", "ERROR_NAMES", "HW_ERROR_NAMES"} <= firmware_names()
    assert len(names) < 60  # the whole table: 186
    assert {"ADDR_PRESENT_POSITION", "ADDR_REALTIME_TICK", "INST_SYNC_READ", "INST_BULK_WRITE"} <= names


def test_instruction_and_error_codes_are_generated():
    spec = protocol.dynamixel2_spec()
    for ins in spec["instructions"]:
        assert getattr(dxl_consts, f"INST_{ins['name']}", ins["code"]) == ins["code"]
    for err in spec["errors"]:
        assert getattr(dxl_consts, f"ERR_{err['name']}", err["code"]) == err["code"]
        assert dxl_consts.ERROR_NAMES[err["code"]] == err["name"]


def test_codegen_layout_codes_are_the_firmwares():
    from firmware_py import message
    from protocol import codegen

    assert codegen._LAYOUT == {"u8": message.U8, "i8": message.I8, "u16": message.U16, "i16": message.I16,
                               "i32": message.I32}
    assert (codegen._LAYOUT_U32_LO, codegen._LAYOUT_CHAR, codegen._LAYOUT_BYTES) == (
        message.U32_LO, message.CHAR, message.BYTES)


def test_fishlink_messages_and_hash():
    spec = protocol.fishlink_spec()
    assert fishlink_msgs.SPEC_HASH == spec["spec_hash"]
    assert (fishlink_msgs.VERSION_MAJOR, fishlink_msgs.VERSION_MINOR) == tuple(spec["version"])
    ids = [m["id"] for m in spec["messages"]]
    assert len(ids) == len(set(ids))
    for cls in fishlink_msgs.MESSAGE_CLASSES:
        m = spec["by_id"][cls.MSG_ID]
        assert cls.NAME == m["name"]
        assert cls.PAYLOAD_LEN == m["payload_size"] == fishlink_msgs.PAYLOAD_LEN[cls.MSG_ID]
        assert cls.CRC_EXTRA == m["crc_extra"] == fishlink_msgs.CRC_EXTRA[cls.MSG_ID]
        assert field_names(cls) == tuple(f["name"] for f in m["field_list"])
        for f in m["field_list"]:
            # units are in the names of physical quantities
            if f["unit"] in ("mrad", "mrad/s", "mHz", "ms", "us", "mV"):
                suffix = {"mrad": "_mrad", "mrad/s": "_mradps", "mHz": "_mhz", "ms": "_ms", "us": "_us", "mV": "_mv"}
                assert f["name"].endswith(suffix[f["unit"]]), f"{m['name']}.{f['name']} lacks its unit"
            if f["unit"].isupper():
                assert f["unit"] in spec["enums"], f"{m['name']}.{f['name']} names an unknown enum"


def test_spec_hash_changes_when_a_message_changes(monkeypatch):
    import json

    original = protocol.fishlink_spec()["spec_hash"]
    text = protocol.spec_text("fishlink.json")
    edited = json.loads(text)
    edited["messages"][1]["fields"][2][1] = "u32"  # COMMAND.freq_mhz widened
    monkeypatch.setattr(protocol, "spec_text", lambda name: json.dumps(edited))
    protocol.fishlink_spec.cache_clear()
    try:
        changed = protocol.fishlink_spec()
        assert changed["spec_hash"] != original
        assert changed["by_name"]["COMMAND"]["crc_extra"] != 158
    finally:
        monkeypatch.undo()
        protocol.fishlink_spec.cache_clear()
    assert protocol.fishlink_spec()["spec_hash"] == original


def test_protocol_readme_message_table_matches_the_spec():
    """The wire document is for people writing another implementation: its table must not drift."""
    import re
    from pathlib import Path

    text = (Path(protocol.__file__).parent / "README.md").read_text()
    rows = re.findall(r"^\| (\d+) \| ([A-Z_]+) \| (\w+) \| (\d+) \| (.+) \|$", text, re.M)
    spec = protocol.fishlink_spec()
    assert len(rows) == len(spec["messages"])
    for mid, name, sender, size, fields in rows:
        m = spec["by_id"][int(mid)]
        assert (m["name"], m["from"], m["payload_size"]) == (name, sender, int(size))
        listed = [f.split()[0] for f in fields.split(", ")]
        assert listed == [f["name"] for f in m["field_list"]], name
