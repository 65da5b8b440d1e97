"""Firmware that cannot be killed (issue 36): a malformed frame, a damaged file or an exception anywhere never
takes the fish down. Each defect found by trying the firmware as a lab's worst day would is a test here."""

from __future__ import annotations

import json
import os
import random

import pytest

from firmware_py import boot, crash, crash_report
from firmware_py.app import Firmware
from firmware_py.hal import fake
from firmware_py.hal.storage import FileStorage
from firmware_py.modes import MODE_FAILSAFE, MODE_IDLE
from protocol import fishlink

from .helpers import run_micropython

FAULT = fishlink.ENUMS["FAULT"]
REASON = fishlink.ENUMS["REASON"]
# PARAM_GET by name (index -1) whose name is HDG_KP\xb0: raised UnicodeError in get_text, the firmware exited
BAD_NAME_FRAME = bytes.fromhex("a55a140003034d00ffff4844475f4b50b0000000000000000000dcd1")


class HostLink(fake.FakeLink):
    """Frames from the host go in with give(); what the fish sent is decoded by the host codec."""

    def __init__(self):
        super().__init__()
        self.stream = fishlink.LinkStream()
        self.heard = []
        self.queue = bytearray()

    def give(self, frame):
        self.queue += frame
        self._load(bytes(self.queue), len(self.queue))
        self.queue = bytearray()

    def send(self, data):
        super().send(data)
        self.heard += self.stream.feed(bytes(data))

    def texts(self):
        return [m.text for m in self.heard if m.name == "STATUS_TEXT"]

    def acks(self):
        return [m for m in self.heard if m.name == "COMMAND_ACK"]


def fish_on_fakes(hal=None, record=None):
    hal = hal or fake.FakeHal()
    hal.ports["link"] = HostLink()
    fish = Firmware(hal, {"servo_ids": [1, 2]}, record=record)
    fish.boot()
    return fish, hal.ports["link"]


def step(fish, n=1):
    for _ in range(n):
        fish.clock.sleep_until(fish.clock.ticks_add(fish.clock.ticks_us(), 10000))
        fish.step(0.01)


# -- 1. one frame ------------------------------------------------------------------------------------------------
def test_a_parameter_name_that_is_not_utf8_is_an_unknown_parameter_not_a_crash():
    fish, link = fish_on_fakes()
    link.give(BAD_NAME_FRAME)
    step(fish, 2)
    acks = link.acks()
    assert [(a.token, a.result, a.reason) for a in acks] == [(77, 1, REASON["UNKNOWN_PARAM"])]
    assert fish.link.handler_errors == 0


def test_the_bad_name_frame_under_micropython_too(tmp_path):
    script = tmp_path / "bad_frame.py"
    script.write_text(f"""
from firmware_py.app import Firmware
from firmware_py.hal import fake
hal = fake.FakeHal()
fish = Firmware(hal, {{"servo_ids": [1, 2]}})
fish.boot()
frame = bytes.fromhex("{BAD_NAME_FRAME.hex()}")
hal.ports["link"]._load(frame, len(frame))
fish.step(0.01)
fish.step(0.01)
print("alive", fish.link.handler_errors, fish.outbox.acks_sent)
""")
    proc = run_micropython(str(script), timeout=60)
    assert proc.returncode == 0 and "alive 0 1" in proc.stdout, proc.stdout + proc.stderr


def test_an_exception_in_a_frame_handler_is_counted_and_reported_not_raised(monkeypatch):
    fish, link = fish_on_fakes()

    def broken(g):
        raise RuntimeError("a bug a frame found")

    monkeypatch.setattr(fish.param_server, "on_get", broken)
    link.give(fishlink.encode("PARAM_GET", token=9, index=0, name=""))
    step(fish, 2)
    assert fish.link.handler_errors == 1
    assert "frame 3 dropped: RuntimeError" in link.texts()
    link.give(fishlink.encode("COMMAND", token=10, command=fishlink.ENUMS["CMD"]["STOP"]))
    step(fish, 2)
    assert [a.token for a in link.acks()] == [10]  # the link still answers


def test_the_fuzzer_finds_no_frame_that_raises_or_breaks_a_bound_under_micropython():
    """The property test: 10^6 frames of every message type with random field bytes and a valid CRC, unsigned
    and signed, through the link server under MicroPython: no exception escapes, no handler raises, no bound is
    broken. (The cycle's p99 with the link full is printed, a benchmark's figure: `micropython -m
    firmware_py.selftest_fuzz N SEED keyed`.)"""
    for mode, frames in (("plain", 600_000), ("keyed", 400_000)):
        proc = run_micropython("-m", "firmware_py.selftest_fuzz", str(frames), "7", mode, heapsize="1M",
                               timeout=200)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        got = dict(line.split() for line in proc.stdout.splitlines())
        assert int(got["frames"]) == frames
        assert got["violations"] == "0" and got["handler_errors"] == "0", got
        assert int(got["acks"]) > frames // 100  # frames were acted on or answered, not all refused
        # (its cycle times, us_p99, are a benchmark's figure, not asserted here: wall time on a shared machine)


# -- 2. files ----------------------------------------------------------------------------------------------------
def damaged_contents(seed: int, good: bytes) -> list[bytes]:
    rng = random.Random(seed)
    out = [b"", b"\xff", b"\x00" * 10, b"[" * 3000, b"{" * 4000, b'{"HDG_KP": 1e306}', b'{"HDG_KP": -1e400}',
           b'{"HDG_KP": "x"}', b'{"HDG_KP": null}', b'{"count": 1e300, "cause": 3}', b'{"clock": [1e300, 2]}',
           b'{"clock": [1, 2], "links": [[300, 1, 2]]}', b'{"clock": [1, 2], "links": {"a": 1}}', b"\xef\xbb\xbf{}",
           b"[]", b"7", b'"text"', bytes(range(256)), good[:-1]]
    out += [good[:k] for k in range(0, len(good), max(1, len(good) // 12))]
    out += [bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 600))) for _ in range(40)]
    for _ in range(40):
        b = bytearray(good)
        b[rng.randrange(len(b))] = rng.getrandbits(8)
        out.append(bytes(b))
    return out


GOOD = {
    "params": json.dumps({"HDG_KP": 2.5, "FS_LINK_MS": 4000}).encode(),
    "link": json.dumps({"clock": [1, 2], "links": [[3, 1, 5]]}).encode(),
    "crash": json.dumps({"count": 1, "cause": "ValueError: x @ a.py:1"}).encode(),
}


@pytest.mark.parametrize("which", ["params", "link", "crash"])
def test_any_bytes_in_a_state_file_boot_a_fish_that_reports_them(tmp_path, which):
    for k, content in enumerate(damaged_contents(hash(which) & 0xFFFF, GOOD[which])):
        folder = tmp_path / str(k)
        folder.mkdir()
        cfg = {"params_file": str(folder / "p.json"), "link_state_file": str(folder / "l.json"),
               "crash_file": str(folder / "c.json")}
        path = {"params": cfg["params_file"], "link": cfg["link_state_file"], "crash": cfg["crash_file"]}[which]
        with open(path, "wb") as f:
            f.write(content)
        hal = fake.FakeHal(bytes(range(32)))
        hal.storage = FileStorage(cfg)
        hal.link_state = FileStorage(cfg, "l.json", "link_state_file")
        hal.crash_store = FileStorage(cfg, "c.json", "crash_file")
        fish, link = fish_on_fakes(hal, crash.CrashRecord(hal.crash_store))
        step(fish, 3)
        assert fish.scheduler.mode in (MODE_IDLE, MODE_FAILSAFE), content
        texts = link.texts()
        assert "crankfish firmware ready" in texts or any(t.startswith("SAFE MODE") for t in texts), (content, texts)


def test_damaged_files_boot_under_micropython(tmp_path):
    """The same bytes under the MicroPython unix port (its json and its str differ from CPython's)."""
    cases = damaged_contents(5, GOOD["params"])[:60]
    data = tmp_path / "cases.bin"
    with open(data, "wb") as f:
        for c in cases:
            f.write(len(c).to_bytes(2, "little") + c)
    script = tmp_path / "files.py"
    script.write_text(f"""
from firmware_py.app import Firmware
from firmware_py.crash import CrashRecord
from firmware_py.hal import fake
from firmware_py.hal.storage import FileStorage
raw = open("{data}", "rb").read()
i = 0
booted = 0
while i < len(raw):
    n = raw[i] | (raw[i + 1] << 8)
    content = raw[i + 2:i + 2 + n]
    i += 2 + n
    for name in ("p.json", "l.json", "c.json"):
        with open("{tmp_path}/" + name, "wb") as f:
            f.write(content)
    cfg = {{"params_file": "{tmp_path}/p.json", "link_state_file": "{tmp_path}/l.json",
           "crash_file": "{tmp_path}/c.json"}}
    hal = fake.FakeHal(bytes(range(32)))
    hal.storage = FileStorage(cfg)
    hal.link_state = FileStorage(cfg, "l.json", "link_state_file")
    hal.crash_store = FileStorage(cfg, "c.json", "crash_file")
    fish = Firmware(hal, {{"servo_ids": [1, 2]}}, record=CrashRecord(hal.crash_store))
    fish.boot()
    fish.step(0.01)
    booted += 1
print("booted", booted)
""")
    proc = run_micropython(str(script), timeout=120, heapsize="2M")
    assert proc.returncode == 0 and f"booted {len(cases)}" in proc.stdout, proc.stdout[-2000:] + proc.stderr


def test_a_damaged_board_config_is_one_line_not_a_traceback(tmp_path):
    for content in (b"\xff\xfe{", b"[" * 5000, b'{"servo_ids": [1, 2], "hal": 3}'):
        path = tmp_path / "board.json"
        path.write_bytes(content)
        proc = run_micropython("-m", "firmware_py", "--config", str(path), timeout=30)
        assert proc.returncode == 2 and "Traceback" not in proc.stdout + proc.stderr, proc.stdout + proc.stderr
        assert len(proc.stdout.strip().splitlines()) == 1


def test_a_saved_file_is_written_to_a_temporary_and_renamed(tmp_path, monkeypatch):
    store = FileStorage({"params_file": str(tmp_path / "p.json")})
    store.save({"A": 1})
    renames = []
    real = os.rename
    monkeypatch.setattr(os, "rename", lambda a, b: (renames.append((a, b)), real(a, b)))
    store.save({"A": 2})
    assert renames == [(str(tmp_path / "p.json.tmp"), str(tmp_path / "p.json"))]
    assert json.loads((tmp_path / "p.json").read_text()) == {"A": 2}


# -- the handler around the loop ---------------------------------------------------------------------------------
class CrashingLink(HostLink):
    """A host link whose port raises in the cycles `crash_in` (an exception no frame handler sees)."""

    def __init__(self, crash_at):
        super().__init__()
        self.crash_at = crash_at
        self.reads = 0

    def recv_into(self, out):
        self.reads += 1
        if self.reads == self.crash_at:
            raise OSError(5, "EIO: the port went away")
        return super().recv_into(out)


class ResettingHal(fake.FakeHal):
    """A fake board whose crash record is a real file and whose reset hands a fresh link to the next boot."""

    def __init__(self, tmp_path, crash_at):
        super().__init__()
        self.crash_store = FileStorage({"crash_file": str(tmp_path / "crash.json")}, "c", "crash_file")
        self.crash_at = list(crash_at)
        self.links = []
        self._new_link()

    def _new_link(self):
        link = CrashingLink(self.crash_at.pop(0) if self.crash_at else -1)
        self.links.append(link)
        self.ports["link"] = link

    def reset(self):
        super().reset()
        self._new_link()


def test_an_exception_out_of_the_loop_is_recorded_the_fish_reset_and_the_cause_reported_at_the_next_boot(tmp_path):
    config = tmp_path / "board.json"
    config.write_text(json.dumps({"servo_ids": [1, 2], "ports": {"dxl": {}, "imu": {}, "link": {}}}))
    hal = ResettingHal(tmp_path, crash_at=[50])
    assert boot.run(str(config), max_cycles=200, hal=hal, boots=2) == 0
    assert hal.resets == 1
    first, second = hal.links
    texts = second.texts()
    assert "last reset: crash 1 in a row" in texts, texts
    assert "OSError: [Errno 5] EIO: the port went away" in texts, texts
    assert any(t.startswith("at test_unkillable.py:") for t in texts), texts
    assert "crankfish firmware ready" in texts
    assert json.loads((tmp_path / "crash.json").read_text())["count"] == 1  # cleared after CLEAN_MS only


def test_a_clean_run_ends_the_row_of_crashes(tmp_path):
    config = tmp_path / "board.json"
    config.write_text(json.dumps({"servo_ids": [1, 2], "ports": {"dxl": {}, "imu": {}, "link": {}}}))
    hal = ResettingHal(tmp_path, crash_at=[20])
    assert boot.run(str(config), max_cycles=crash.CLEAN_MS // 10 + 5, hal=hal, boots=2) == 0
    assert not (tmp_path / "crash.json").exists()


def test_crashes_in_a_row_boot_into_safe_mode_and_a_reboot_ends_it(tmp_path):
    config = tmp_path / "board.json"
    config.write_text(json.dumps({"servo_ids": [1, 2], "ports": {"dxl": {}, "imu": {}, "link": {}}}))
    (tmp_path / "params.json").write_text('{"HDG_KP": 5.0}')
    hal = ResettingHal(tmp_path, crash_at=[10] * crash.SAFE_AFTER + [-1])
    hal.storage = FileStorage({"params_file": str(tmp_path / "params.json")})
    assert boot.run(str(config), max_cycles=30, hal=hal, boots=crash.SAFE_AFTER + 1) == 0
    safe = hal.links[crash.SAFE_AFTER]
    texts = safe.texts()
    assert f"SAFE MODE: {crash.SAFE_AFTER} crashes in a row" in texts, texts
    assert "safe mode: defaults, no propulsion; REBOOT ends it" in texts
    tel = [m for m in safe.heard if m.name == "TELEMETRY"]
    assert tel and all(m.mode == 4 and m.fault_flags & FAULT["SAFE_MODE"] for m in tel)

    # in safe mode: the defaults, swimming and CLEAR_FAULT refused with the reason, STOP and REBOOT accepted
    hal = ResettingHal(tmp_path, crash_at=[])
    hal.storage = FileStorage({"params_file": str(tmp_path / "params.json")})
    record = crash.CrashRecord(hal.crash_store)
    fish, link = fish_on_fakes(hal, record)
    assert fish.safe_mode and fish.params.get("HDG_KP") == 2.0
    cmd = fishlink.ENUMS["CMD"]
    for token, command in ((1, "SWIM"), (2, "CLEAR_FAULT"), (3, "STOP"), (4, "REBOOT")):
        link.give(fishlink.encode("COMMAND", token=token, command=cmd[command], freq_mhz=500))
        step(fish, 1)
    got = {a.token: (a.result, a.detail) for a in link.acks()}
    assert got[1] == (1, "failsafe: safe mode: 3 crashes")
    assert got[2][0] == 1 and "safe mode" in got[2][1]
    assert got[3][0] == 0 and got[4] == (0, "rebooting")
    assert fish.commands.reboot


def test_reboot_runs_the_boot_again_without_a_crash(tmp_path):
    config = tmp_path / "board.json"
    config.write_text(json.dumps({"servo_ids": [1, 2], "ports": {"dxl": {}, "imu": {}, "link": {}}}))
    hal = ResettingHal(tmp_path, crash_at=[])
    hal.links[0].give(fishlink.encode("COMMAND", token=5, command=fishlink.ENUMS["CMD"]["REBOOT"]))
    assert boot.run(str(config), max_cycles=20, hal=hal, boots=2) == 0
    assert hal.resets == 1 and not (tmp_path / "crash.json").exists()
    assert [(a.token, a.detail) for a in hal.links[0].acks()] == [(5, "rebooting")]
    assert "crankfish firmware ready" in hal.links[1].texts()


def test_a_crash_cause_names_the_exception_and_its_line():
    def inner():
        raise ValueError("bad value")

    try:
        inner()
    except ValueError as exc:
        text = crash_report.describe(exc)
    assert text.startswith("ValueError: bad value @ test_unkillable.py:")
    assert len(text) <= crash.TEXT_MAX


def test_a_bridged_link_nobody_reads_never_stalls_the_simulation(tmp_path):
    """`crankfish sim serve` blocked in the link's write once the pty's buffer was full (nobody connected): the
    emulated devices stopped answering, and a host connecting 40 s after start found FAILSAFE SERVO_COMM + IMU_LOSS
    + WATCHDOG. What nobody reads is lost and counted, as on a radio; a host connecting late finds the fish idle,
    fault-free."""
    from hil_sim.sil import LockstepSil

    bridge = tmp_path / "fish0"
    with LockstepSil(tmp_path / "sim", bridge=bridge, host_heartbeat=False) as sil:
        sil.run_until(40.0)  # 40 s of telemetry, heartbeats and texts: far beyond a pty's buffer
        assert sil.link_counters["bridge_lost"] > 3000  # (the fish sends ~280 bytes a second idle)
        fd = os.open(str(bridge), os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            while True:  # what the buffer held from before: the host drops it, as a host opening a port does
                try:
                    if not os.read(fd, 4096):
                        break
                except BlockingIOError:
                    break
            sil.run_until(43.0)
            stream = fishlink.LinkStream()
            data = b""
            while True:
                try:
                    chunk = os.read(fd, 4096)
                except BlockingIOError:
                    break
                if not chunk:
                    break
                data += chunk
        finally:
            os.close(fd)
    heard = [m for m in stream.feed(data) if m.name == "TELEMETRY"]
    assert len(heard) >= 20
    assert all(m.mode == fishlink.ENUMS["MODE"]["IDLE"] and m.fault_flags == 0 for m in heard)


def test_under_a_bad_signature_flood_at_the_read_budget_every_stop_acts_and_the_cycle_stays_in_budget():
    """68 bad-signature frames every cycle (2,040 bytes: what the link server reads a cycle, 2.2 times a 921,600
    baud line) and the key holder's STOP after them every 10th cycle, under MicroPython: every STOP acts (the
    last may still be in the backlog), every forged frame is refused. (The cycle's p99 under the flood is the
    benchmark's figure: `micropython -m firmware_py.selftest_cycle 3000 flood 68`.)"""
    proc = run_micropython("-m", "firmware_py.selftest_cycle", "2000", "flood", "68", heapsize="512K", timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    got = {k: int(v) for k, v in (line.split() for line in proc.stdout.splitlines())}
    assert got["stops_acked"] >= got["stops_sent"] - 1 and got["stops_sent"] == 200
    assert got["flood_refused"] == got["flood_frames"] == 68 * 2000  # (us_p99: the benchmark's figure)
