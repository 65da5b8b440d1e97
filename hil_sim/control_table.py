"""The XC430-T150BB-T control table as a servo keeps it: bytes, items from protocol/dynamixel2.json, and the
access rules that decide a status packet's error number.

Rules (e-Manual; docs/dynamixel.md §2, §6): EEPROM items (address < 64) only with torque off; read-only
items, undefined addresses and addresses past the table give Access Error (7); a write that covers part of
an item gives Data Length Error (5); a value outside the item's range gives Data Range Error (4), outside a
configured limit (velocity, PWM, position limits) Data Limit Error (6).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable
from typing import Any

import protocol

SPEC = protocol.dynamixel2_spec()
ERR = SPEC["error_codes"]
RESULT_FAIL = ERR["RESULT_FAIL"]
INSTRUCTION_ERROR = ERR["INSTRUCTION_ERROR"]
CRC_ERROR = ERR["CRC_ERROR"]
DATA_RANGE_ERROR = ERR["DATA_RANGE_ERROR"]
DATA_LENGTH_ERROR = ERR["DATA_LENGTH_ERROR"]
DATA_LIMIT_ERROR = ERR["DATA_LIMIT_ERROR"]
ACCESS_ERROR = ERR["ACCESS_ERROR"]
MODE_POSITION = next(m["value"] for m in SPEC["operating_modes"] if m["name"] == "POSITION")

INDIRECT_BLOCKS = tuple((b["address_first"], b["data_first"], b["count"]) for b in SPEC["indirect"]["blocks"])
TABLE_SIZE = 662
GOAL_ITEMS = ("GOAL_PWM", "GOAL_VELOCITY", "GOAL_POSITION")


def _items() -> list[dict[str, Any]]:
    items = [dict(item) for item in SPEC["control_table"]]
    for block, (addr0, data0, count) in enumerate(INDIRECT_BLOCKS):
        for k in range(count):
            n = block * 28 + k + 1
            items.append({"name": f"INDIRECT_ADDRESS_{n}", "address": addr0 + 2 * k, "size": 2, "access": "RW",
                          "area": "RAM", "default": data0 + k, "min": 64, "max": TABLE_SIZE - 1,
                          "signed": False, "indirect_data": data0 + k})
            items.append({"name": f"INDIRECT_DATA_{n}", "address": data0 + k, "size": 1, "access": "RW",
                          "area": "RAM", "default": 0, "signed": False, "indirect_of": addr0 + 2 * k})
    return items


ITEMS: list[dict[str, Any]] = _items()
BY_NAME: dict[str, dict[str, Any]] = {item["name"]: item for item in ITEMS}
for _item in ITEMS:
    _size = _item["size"]
    _item["struct"] = struct.Struct("<" + {1: "b", 2: "h", 4: "i"}[_size] if _item["signed"]
                                    else "<" + {1: "B", 2: "H", 4: "I"}[_size])
    _item["lo"] = -(1 << (8 * _size - 1)) if _item["signed"] else 0
    _item["hi"] = (1 << (8 * _size - 1)) - 1 if _item["signed"] else (1 << (8 * _size)) - 1
INDIRECT_DATA = tuple((data0, data0 + count) for _, data0, count in INDIRECT_BLOCKS)  # address ranges
OWNER: list[dict[str, Any] | None] = [None] * TABLE_SIZE
for _item in ITEMS:
    for _a in range(_item["address"], _item["address"] + _item["size"]):
        OWNER[_a] = _item


class ItemRun:
    """Consecutive items stored with one struct pack (saturating like ControlTable.set, never bumping the
    version): how a servo refreshes its present values before every read without a dozen set() calls."""

    def __init__(self, names: tuple[str, ...]):
        items = [BY_NAME[name] for name in names]
        for a, b in zip(items, items[1:], strict=False):
            if a["address"] + a["size"] != b["address"]:
                raise ValueError(f"{b['name']} does not follow {a['name']}")
        if any(item["access"] == "RW" for item in items):
            raise ValueError("ItemRun: read-only items only (a settings change must bump the table's version)")
        self.address = items[0]["address"]
        self.end = items[-1]["address"] + items[-1]["size"]  # one past the last byte
        self.struct = struct.Struct("<" + "".join(item["struct"].format[1:] for item in items))
        self.bounds = [(item["lo"], item["hi"]) for item in items]

    def store(self, table: ControlTable, values: tuple[int, ...]) -> None:
        if len(values) != len(self.bounds):
            raise ValueError(f"ItemRun: {len(values)} values for {len(self.bounds)} items")
        try:  # values in range, as they nearly always are: packed as they are
            self.struct.pack_into(table.mem, self.address, *values)
        except struct.error:  # one out of its item's range: all saturated, as ControlTable.set saturates
            clipped = [lo if v < lo else hi if v > hi else v for v, (lo, hi) in zip(values, self.bounds, strict=True)]
            self.struct.pack_into(table.mem, self.address, *clipped)


def _gather(targets: list[int]) -> Callable[[bytearray], bytes]:
    """The bytes at `targets` of a table's memory (-1: nothing there, reads 0), as one call."""
    if len(targets) > 1 and min(targets) >= 0:
        get = operator.itemgetter(*targets)
        return lambda mem: bytes(get(mem))
    return lambda mem: bytes([mem[a] if a >= 0 else 0 for a in targets])


class ControlTable:
    """Bytes plus rules. `write()` returns an error number (0 = accepted) and applies nothing on error.

    `limits` is asked for the dynamic bounds (operating mode, limits) and `on_write(item, old, new)` is called
    for every item a successful write changed, so the servo can react (mode change, torque, ...).
    """

    def __init__(self, model_number: int = 1070, firmware_version: int = 52, dxl_id: int = 1):
        self.mem = bytearray(TABLE_SIZE)
        self.version = 0  # bumped by every settings change, so a servo knows when to re-read its settings
        self.goal_version = 0  # bumped by a change of a goal item (every control cycle: re-read only those)
        self.on_write: Callable[[dict[str, Any], int, int], None] | None = None
        self.watchdog_tripped = False
        self._indirect_reads: dict[tuple[int, int], tuple[int, int, bytes, Callable[[bytearray], bytes]]] = {}
        self.reset(eeprom=True)
        self.set("MODEL_NUMBER", model_number)
        self.set("FIRMWARE_VERSION", firmware_version)
        self.set("ID", dxl_id)

    # -- raw access ------------------------------------------------------------------------------
    def get(self, name: str) -> int:
        item = BY_NAME[name]
        return item["struct"].unpack_from(self.mem, item["address"])[0]

    def set(self, name: str, value: int) -> None:
        """Store a value without any rule (the servo's own updates of its read-only items), saturating."""
        item = BY_NAME[name]
        value = int(value)
        if value < item["lo"]:
            value = item["lo"]
        elif value > item["hi"]:
            value = item["hi"]
        item["struct"].pack_into(self.mem, item["address"], value)
        if item["access"] == "RW":  # read-only items (present values) never change a servo's settings
            if item["name"] in GOAL_ITEMS:
                self.goal_version += 1
            else:
                self.version += 1

    def reset(self, eeprom: bool, keep: tuple[str, ...] = ()) -> None:
        """Defaults for the RAM area, and the EEPROM area too if asked (except the items in `keep`)."""
        for item in ITEMS:
            if item["area"] == "EEPROM" and not eeprom:
                continue
            if item["name"] in keep or item["name"] in ("MODEL_NUMBER", "FIRMWARE_VERSION", "MODEL_INFORMATION"):
                continue
            self.set(item["name"], item.get("default", 0))
        self.watchdog_tripped = False
        self.version += 1

    def eeprom_bytes(self) -> bytes:
        return bytes(self.mem[:64])

    # -- protocol access ---------------------------------------------------------------------------
    def _resolve(self, address: int) -> int:
        """An indirect data address resolves to the address its indirect address item points at."""
        item = OWNER[address]
        if item is not None and "indirect_of" in item:
            target = int.from_bytes(self.mem[item["indirect_of"] : item["indirect_of"] + 2], "little")
            return target
        return address

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error, data). Undefined bytes inside a read read as 0; a read past the table is an Access Error."""
        if length == 0 or address + length > TABLE_SIZE or OWNER[address] is None:
            return ACCESS_ERROR, b""
        if not any(lo < address + length and address < hi for lo, hi in INDIRECT_DATA):
            return 0, bytes(self.mem[address : address + length])  # undefined bytes are never written: 0
        mem = self.mem
        plan = self._indirect_reads.get((address, length))
        if plan is None or mem[plan[0]:plan[1]] != plan[2]:  # the Indirect Address items it used have changed
            plan = self._plan_read(address, length)
            self._indirect_reads[(address, length)] = plan
        return 0, plan[3](mem)

    def _plan_read(self, address: int, length: int) -> tuple[int, int, bytes, Callable[[bytearray], bytes]]:
        """How a read through indirect data resolves, byte by byte (-1: nothing there, reads 0), and the Indirect
        Address bytes [lo, hi) it depends on with their values: the cyclic read of a master resolves once, not 18
        items per request."""
        sources = [OWNER[address + k]["indirect_of"] for k in range(length)
                   if OWNER[address + k] is not None and "indirect_of" in OWNER[address + k]]
        lo, hi = (min(sources), max(sources) + 2) if sources else (0, 0)
        targets = []
        for k in range(length):
            a = self._resolve(address + k)
            targets.append(a if 0 <= a < TABLE_SIZE else -1)
        return lo, hi, bytes(self.mem[lo:hi]), _gather(targets)

    def write(self, address: int, data: bytes, torque_on: bool, mode: int) -> int:
        """Check then apply a write; return the error number (0 if applied, nothing applied otherwise)."""
        error, changes = self._plan(address, bytes(data), torque_on, mode)
        if error:
            return error
        for item, value in changes:
            old = self.get(item["name"])
            self.set(item["name"], value)
            if self.on_write is not None:
                self.on_write(item, old, value)
        return 0

    def _plan(self, address: int, data: bytes, torque_on: bool, mode: int) -> tuple[int, list]:
        """(error, [(item, value)]) for a write, applying nothing. Through Indirect Data the bytes go where
        their Indirect Addresses point, grouped into runs of consecutive targets; each run must cover whole
        items, as a direct write must (the e-Manual's example: Data 1-4 -> Goal Position 116-119, Data 5 ->
        LED 65, written in one 5-byte write)."""
        if not data or address + len(data) > TABLE_SIZE:
            return ACCESS_ERROR, []
        first = OWNER[address]
        if first is not None and "indirect_of" in first and all(  # (a direct write stops at its first byte)
                OWNER[address + k] is not None and "indirect_of" in OWNER[address + k] for k in range(len(data))):
            targets = [self._resolve(address + k) for k in range(len(data))]
            runs: list[tuple[int, int]] = []  # (first target, first byte of data)
            for k, target in enumerate(targets):
                if not runs or target != targets[k - 1] + 1:
                    runs.append((target, k))
            changes: list = []
            for n, (target, first) in enumerate(runs):
                last = runs[n + 1][1] if n + 1 < len(runs) else len(data)
                if any("indirect_of" in (OWNER[t] or {}) for t in range(target, target + last - first)):
                    return ACCESS_ERROR, []  # an indirect address pointing at indirect data
                error, part = self._plan(target, data[first:last], torque_on, mode)
                if error:
                    return error, []
                changes += part
            return self._check_all(changes, mode)
        changes = []
        a = address
        end = address + len(data)
        while a < end:
            item = OWNER[a]
            if item is None:
                return ACCESS_ERROR, []
            if item["address"] != a:
                return DATA_LENGTH_ERROR, []
            if item["access"] != "RW":
                return ACCESS_ERROR, []
            if item["area"] == "EEPROM" and torque_on:
                return ACCESS_ERROR, []
            if a + item["size"] > end:
                return DATA_LENGTH_ERROR, []
            value = int.from_bytes(data[a - address : a - address + item["size"]], "little", signed=item["signed"])
            changes.append((item, value))
            a += item["size"]
        return self._check_all(changes, mode)

    def _check_all(self, changes: list, mode: int) -> tuple[int, list]:
        pending = {item["name"]: value for item, value in changes}
        for item, value in changes:
            error = self._check_value(item, value, pending, mode)
            if error:
                return error, []
        return 0, changes

    def _value(self, name: str, pending: dict[str, int]) -> int:
        return pending[name] if name in pending else self.get(name)

    def _check_value(self, item: dict[str, Any], value: int, pending: dict[str, int], mode: int) -> int:
        name = item["name"]
        if "values" in item and value not in item["values"]:
            return DATA_RANGE_ERROR
        if "min" in item and not item["min"] <= value <= item["max"]:
            return DATA_RANGE_ERROR
        if name in GOAL_ITEMS and self.watchdog_tripped:
            return DATA_RANGE_ERROR
        if name == "GOAL_PWM":
            limit = self._value("PWM_LIMIT", pending)
            if abs(value) > limit:
                return DATA_LIMIT_ERROR
        elif name == "GOAL_VELOCITY":
            limit = self._value("VELOCITY_LIMIT", pending)
            if abs(value) > limit:
                return DATA_LIMIT_ERROR
        elif name == "GOAL_POSITION" and mode == MODE_POSITION:
            lo, hi = self._value("MIN_POSITION_LIMIT", pending), self._value("MAX_POSITION_LIMIT", pending)
            if not lo <= value <= hi:
                return DATA_LIMIT_ERROR
        elif name == "MIN_VOLTAGE_LIMIT" and value > self._value("MAX_VOLTAGE_LIMIT", pending):
            return DATA_RANGE_ERROR
        return 0
