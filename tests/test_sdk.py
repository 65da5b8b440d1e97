"""The host SDK and the CLI's driving commands against a simulated fish (sim://), and their errors."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

import host_sdk
from firmware_py import params as firmware_params
from hil_sim import scenario
from host_sdk import client
from protocol import fishlink

pytestmark = pytest.mark.wall_clock  # wall-clock timing or many processes: one at a time (tests/conftest.py)


@pytest.fixture(scope="module")
def fish():
    with host_sdk.connect("sim://", timeout_s=5.0) as f:
        yield f


def test_swim_turn_heading_stop_and_telemetry(fish):
    assert fish.heartbeat.spec_hash == fishlink.SPEC_HASH
    fish.swim(1.0)
    fish.wait(4.0)
    assert fish.last_telemetry.mode == 1 and fish.last_telemetry.freq_mhz == 1000
    fish.turn(math.radians(-60), 1.0)
    fish.wait(2.0)
    assert fish.last_telemetry.mode == 2
    fish.hold_heading(-0.5, 1.0)
    fish.wait_until(lambda f: abs(f.last_telemetry.heading_mrad + 500) < 150, timeout_s=30)
    assert fish.heading_samples and fish.truth()["t"][-1] > 6
    seen = []
    fish.on("TELEMETRY", seen.append)
    frames = [next(iter(fish.telemetry())) for _ in range(3)]
    assert len(frames) == 3 and seen
    fish.stop()
    fish.wait(1.0)
    assert fish.last_telemetry.mode == 0


def test_parameters_through_the_sdk(fish):
    assert fish.params.get("HDG_KP") == 2.0
    fish.params.set("HDG_KP", 2.5)
    assert fish.params.get("HDG_KP") == 2.5
    with pytest.raises(client.CommandRejectedError, match="OUT_OF_RANGE"):
        fish.params.set("HDG_KP", 99)
    with pytest.raises(client.CommandRejectedError, match="UNKNOWN_PARAM"):
        fish.params.get("NO_SUCH")
    table = fish.params.list()
    assert len(table) == len(firmware_params.TABLE) and table["LOOP_HZ"]["value"] == 100
    assert table["LOOP_HZ"]["unit"] == "Hz"


def test_rejected_commands_raise_with_the_firmware_reason(fish):
    with pytest.raises(client.CommandRejectedError, match="NOT_IN_FAILSAFE"):
        fish.clear_fault()
    with pytest.raises(ValueError, match="freq_hz"):
        fish.swim(0.0)


class _FakeLink:
    """A link whose fish speaks another spec."""

    def __init__(self, spec_hash):
        self.frames = [
            fishlink.decode_frame(
                fishlink.encode(
                    "HEARTBEAT", spec_version_major=2, spec_version_minor=7, spec_hash=spec_hash, sender="FISH"
                )
            )
        ]
        self.t = 0.0

    def poll(self, timeout_s):
        self.t += timeout_s
        out, self.frames = self.frames, []
        return out

    def now_s(self):
        return self.t

    def send(self, message, /, **fields):
        pass

    def close(self):
        pass


def test_a_fish_with_another_spec_is_refused_naming_both_versions():
    with pytest.raises(client.SpecMismatchError) as info:
        client.Fish(_FakeLink(0x12345678))
    text = str(info.value)
    assert "2.7" in text and "0x12345678" in text and f"0x{fishlink.SPEC_HASH:08X}" in text


def test_connect_times_out_with_a_clear_error():
    with pytest.raises(client.FishTimeoutError, match="no heartbeat"):
        host_sdk.connect("loop://", timeout_s=0.3)
    with pytest.raises(client.FishError, match="cannot open"):
        host_sdk.connect("/dev/ttyNOPE")
    with pytest.raises(ValueError, match="unknown option"):
        host_sdk.connect("sim://?warp=9")
    with pytest.raises(ValueError, match="runtime"):
        host_sdk.connect("sim://?runtime=jython")
    with pytest.raises(ValueError, match="x 'east' is not a number"):
        host_sdk.connect("sim://?x=east")
    with pytest.raises(ValueError, match="seed"):
        host_sdk.connect("sim://?seed=-1")


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "host_sdk.cli", *args], capture_output=True, text=True, timeout=300)


def test_cli_drives_a_simulated_fish():
    proc = run_cli("swim", "--port", "sim://", "--freq-hz", "1", "--for", "2")
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0 and lines[0].startswith("SYMMETRIC   1.00 -> "), proc.stdout + proc.stderr
    assert lines[-1].startswith("stopped after 2 s: IDLE"), proc.stdout  # attached: it stops the fish at the end
    proc = run_cli("params", "--port", "sim://", "--set", "HDG_KP=3")
    assert proc.returncode == 0 and any(
        line.startswith("HDG_KP") and " 3 " in line for line in proc.stdout.splitlines()
    )


@pytest.mark.parametrize(
    "args,code,text",
    [
        (["swim", "--port", "sim://", "--freq-hz", "9"], 2, "freq-hz"),
        (["status", "--port", "/dev/ttyNOPE"], 1, "cannot open"),
        (["params", "--port", "sim://", "--set", "HDG_KP"], 2, "NAME=VALUE"),
        (["params", "--port", "sim://", "--set", "HDG_KP=99"], 1, "OUT_OF_RANGE"),
    ],
)
def test_cli_errors_are_one_line(args, code, text):
    proc = run_cli(*args)
    assert proc.returncode == code and text in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


@pytest.mark.parametrize(
    "name,within_s", [("link-loss", 3.2), ("servo-overload", 0.6), ("imu-dropout", 0.8), ("low-battery", 2.3)]
)
def test_fault_scenarios_end_in_the_safe_state(tmp_path, name, within_s):
    result = scenario.run(name, tmp_path, client=host_sdk.Fish)
    m = result.metrics
    assert m["failsafe_after_s"] <= within_s
    assert m["cause_reported"] and m["propulsion_stopped"] and m["motor2_neutral"] and m["held_until_end"]
    # nothing lost: the stream decoder saw no gap, and every frame's seq is the one before + 1 (mod 256)
    seqs = [msg.seq for _, msg in result.frames]
    assert m["lost_frames"] == 0 and len(seqs) > 90
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))


def test_sim_serve_is_a_fish_on_a_pty_for_any_client(tmp_path):
    import signal
    import time

    link = tmp_path / "fish0"
    serve = subprocess.Popen([sys.executable, "-m", "host_sdk.cli", "sim", "serve", "--link", str(link)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert link.exists(), serve.stderr.read() if serve.poll() is not None else "no link"
        proc = run_cli("swim", "--port", str(link), "--freq-hz", "1", "--for", "1.5")
        if proc.returncode != 0:  # say what state the fish is in
            proc.stderr += run_cli("status", "--port", str(link)).stdout
        assert proc.returncode == 0 and proc.stdout.startswith("SYMMETRIC"), proc.stdout + proc.stderr
        with host_sdk.connect(str(link)) as f:  # pyserial on the pty: the real serial path
            assert f.heartbeat.spec_hash == fishlink.SPEC_HASH
            f.stop()
            f.wait(0.5)
            assert f.last_telemetry.mode == 0
    finally:
        serve.send_signal(signal.SIGTERM)
        _, err = serve.communicate(timeout=20)
    assert serve.returncode == 0 and "stopped" in err and not link.exists()


def test_sim_realtime_paces_on_wall_time():
    import time

    with host_sdk.connect("sim://?realtime=1") as f:
        t0, s0 = time.monotonic(), f.sim.sim_us / 1e6
        f.swim(1.0)
        f.wait(1.0)
        wall, sim = time.monotonic() - t0, f.sim.sim_us / 1e6 - s0
        assert f.last_telemetry.mode == 1
        assert 0.8 < sim / wall <= 1.05  # sim time follows wall time, never ahead


def test_back_to_back_on_a_loop_pair():
    """loop://NAME connects the SDK to a scripted fish in this process (python-can's virtual bus, pymodbus's
    null modem): a fish that beats, acknowledges, refuses, and sends telemetry; the client sees exactly that."""
    import threading

    from host_sdk import transports

    fish_end = transports.open_link("loop://b2b", side="FISH")
    stop = threading.Event()
    heard = []

    def play_the_fish():
        seq = 0
        beat = dict(spec_version_major=fishlink.VERSION[0], spec_version_minor=fishlink.VERSION[1],
                    spec_hash=fishlink.SPEC_HASH, mode="IDLE")
        k = 0
        while not stop.is_set():
            if k % 10 == 0:  # a fish beats on its own (5 Hz here); the host end may not be there yet
                fish_end.send("HEARTBEAT", **beat)
            k += 1
            for msg in fish_end.poll(0.02):
                heard.append(msg)
                if msg.name == "COMMAND":
                    ok = msg.enum_name("command") == "SWIM"
                    fish_end.send("COMMAND_ACK", token=msg.token, request_msg_id=1, command=msg.command,
                                  result="ACCEPTED" if ok else "REJECTED", reason="NONE" if ok else "BUSY",
                                  detail="SYMMETRIC" if ok else "not now")
                    seq += 1
                    fish_end.send("TELEMETRY", time_ms=seq, mode="SYMMETRIC" if ok else "IDLE", freq_mhz=1000)

    player = threading.Thread(target=play_the_fish, daemon=True)
    player.start()
    try:
        with host_sdk.connect("loop://b2b", timeout_s=2.0) as fish:
            fish.swim(1.0)
            fish.wait_until(lambda f: f.last_telemetry is not None, timeout_s=2.0)
            assert fish.last_telemetry.enum_name("mode") == "SYMMETRIC"
            with pytest.raises(client.CommandRejectedError, match="BUSY"):
                fish.stop()
            fish.wait(1.2)  # long enough for the host's own heartbeat
    finally:
        stop.set()
        player.join(timeout=2)
        fish_end.close()
    names = [m.name for m in heard]
    assert "COMMAND" in names and "HEARTBEAT" in names and all(m.sender == "HOST" for m in heard)
