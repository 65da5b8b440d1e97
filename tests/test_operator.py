"""Driving a fish as an operator: attached commands and the console against `sim serve` in real time, the
Foxglove views (MCAP logs and the live WebSocket server, checked with a client speaking the Foxglove protocol),
and the rough edges a new user found."""

from __future__ import annotations

import base64
import fcntl
import json
import math
import os
import re
import select
import signal
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import jsonschema
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

import host_sdk
from hil_sim import scenario
from host_sdk.live import FoxgloveLive, layout_json

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "host_sdk.cli"]
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[=>]|\r")


def run_cli(*args: str, timeout: float = 120, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout, cwd=str(ROOT), **kwargs)


def protobuf_class(name: str, descriptor_set: bytes):
    """The message class of a well-known Foxglove schema, from the FileDescriptorSet the producer sent."""
    files = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


# -- a simulated fish in real time on a pty --------------------------------------------------------------------
class Served:
    def __init__(self, tmp_path: Path, *extra: str):
        self.link = tmp_path / "fish0"
        self.proc = subprocess.Popen([*CLI, "sim", "serve", "--link", str(self.link), *extra], cwd=str(ROOT),
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        while not self.link.exists() and time.monotonic() < deadline and self.proc.poll() is None:
            time.sleep(0.05)
        if not self.link.exists():
            self.close()
            pytest.fail(f"sim serve did not publish its link: {self.err}")
        self.err = ""

    def stderr_line(self, pattern: str, timeout_s: float = 20) -> re.Match:
        """Read sim serve's stderr until a line matches."""
        deadline = time.monotonic() + timeout_s
        fd = self.proc.stderr.fileno()
        while time.monotonic() < deadline:
            found = re.search(pattern, self.err)
            if found:
                return found
            ready, _, _ = select.select([fd], [], [], 0.2)
            if ready:
                self.err += os.read(fd, 65536).decode(errors="replace")
        pytest.fail(f"sim serve never said {pattern!r}: {self.err}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10)
        self.err = getattr(self, "err", "") + (err or "")


@pytest.fixture
def served(tmp_path):
    s = Served(tmp_path)
    yield s
    s.close()


@pytest.mark.wall_clock
def test_attached_swim_holds_the_link_then_stops_the_fish(served):
    """`swim --for 5` keeps the link alive (heartbeats, no link-loss failsafe although the link-loss delay is
    3 s), shows the status line, then sends STOP: the last line is the state after it."""
    proc = run_cli("swim", "--port", str(served.link), "--freq-hz", "1", "--for", "5")
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert len(lines) >= 5 and lines[0].startswith("SYMMETRIC"), proc.stdout
    assert all("FAILSAFE" not in line and "LINK_LOSS" not in line for line in lines), proc.stdout
    assert lines[-1].startswith("stopped after 5 s: IDLE"), proc.stdout
    assert re.search(r"1\.00 -> (0\.9\d|1\.0\d) Hz", lines[-2]), lines[-2]  # commanded -> achieved
    # one-shot status: the state now (IDLE after the attached command's STOP), degrees, link quality
    proc = run_cli("status", "--port", str(served.link))
    assert proc.returncode == 0 and proc.stdout.startswith("IDLE") and " deg " in proc.stdout
    assert "link 100 %" in proc.stdout, proc.stdout


@pytest.mark.wall_clock
def test_ctrl_c_stops_an_attached_command_and_detach_leaves_it_swimming(served):
    # the CLI processes below each take a second or more to start on a busy machine: more than FS_LINK_MS (3 s)
    # may pass between the detached swim and the stop, and the fish would (rightly) stop itself first
    assert run_cli("params", "--port", str(served.link), "--set", "FS_LINK_MS=15000").returncode == 0
    heading = subprocess.Popen([*CLI, "heading", "--port", str(served.link), "--target-deg", "30"], cwd=str(ROOT),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = heading.stdout.readline()  # not a terminal: one status line a second
        assert first.startswith("HEADING"), first + heading.stderr.read()
        heading.send_signal(signal.SIGINT)
        out, err = heading.communicate(timeout=30)
    finally:
        if heading.poll() is None:
            heading.kill()
            heading.communicate(timeout=10)
    assert heading.returncode == 0, err
    assert out.splitlines()[-1].startswith("stopped after Ctrl-C: IDLE"), out
    proc = run_cli("swim", "--port", str(served.link), "--freq-hz", "0.8", "--detach")
    assert proc.returncode == 0 and proc.stdout.startswith("SYMMETRIC   0.80"), proc.stdout + proc.stderr
    assert "failsafe" in proc.stderr, proc.stderr
    proc = run_cli("status", "--port", str(served.link))
    assert proc.stdout.startswith("SYMMETRIC"), proc.stdout  # still swimming after the detached command left
    assert run_cli("stop", "--port", str(served.link)).stdout.startswith("IDLE")


class Terminal:
    """A program on a real pseudo-terminal, read and typed at by the test."""

    def __init__(self, args: list[str], env: dict):
        self.master, slave = os.openpty()
        def controlling_terminal() -> None:  # a session of its own with this pty as its terminal (Ctrl-C: SIGINT)
            os.setsid()
            fcntl.ioctl(0, termios.TIOCSCTTY, 0)

        self.proc = subprocess.Popen(args, stdin=slave, stdout=slave, stderr=slave, cwd=str(ROOT), env=env,
                                     preexec_fn=controlling_terminal)
        os.close(slave)
        self.screen = ""

    def expect(self, pattern: str, timeout_s: float = 20) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = re.search(pattern, self.screen)
            if found:
                self.screen = self.screen[found.end():]
                return found.group(0)
            ready, _, _ = select.select([self.master], [], [], 0.2)
            if ready:
                try:
                    self.screen += ANSI.sub("", os.read(self.master, 65536).decode(errors="replace"))
                except OSError:
                    break
        pytest.fail(f"never saw {pattern!r} on the terminal; it shows: {self.screen[-2000:]!r}")

    def type(self, text: str) -> None:
        os.write(self.master, text.encode())

    def close(self) -> int:
        try:
            return self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait(timeout=10)
        finally:
            os.close(self.master)


@pytest.mark.wall_clock
def test_console_on_a_terminal_drives_the_fish(served, tmp_path):
    env = {**os.environ, "TERM": "xterm", "PROMPT_TOOLKIT_NO_CPR": "1", "COLUMNS": "160", "LINES": "30"}
    term = Terminal([*CLI, "console", "--port", str(served.link), "--history-file", str(tmp_path / "hist")], env)
    try:
        term.expect(r"connected to .*fish0")
        term.expect("fish>")
        t0 = time.monotonic()
        for typed, answer in [("swim 1.0", "swimming at 1 Hz"), ("param HDG_KP 2.5", r"HDG_KP = 2\.5"),
                              ("turn 500", r"error: theta2: 500 deg is beyond \+-90 deg"),  # in the degrees typed
                              ("backflip", "unknown command 'backflip'")]:
            term.type(typed + "\r")  # typed ahead is kept by the terminal until the prompt reads it
            term.expect(answer)  # (printed by the fish's thread: the next prompt may be drawn before or after it)
        time.sleep(max(0.0, 4.0 - (time.monotonic() - t0)))  # past the link-loss delay: the console holds the link
        term.type("status\r")
        line = term.expect(r"(SYMMETRIC|FAILSAFE) +[\d.]+ -> [^\n]*faults [A-Z_,a-z]+")
        assert line.strip().startswith("SYMMETRIC") and "faults none" in line, line
        time.sleep(0.5)  # at the prompt again: Ctrl-C is a key there
        term.type("\x03")  # Ctrl-C stops the fish, the console stays
        term.expect("Ctrl-C: stopping the fish")
        term.expect("stopped")  # printed by the fish's thread: the new prompt may come before or after it
        time.sleep(0.5)
        term.type("status\r")
        term.expect(r"IDLE +[\d.]+ -> ")
        term.type("quit\r")
        term.expect("left the console: IDLE")
    finally:
        code = term.close()
    assert code == 0
    assert "swim 1.0" in (tmp_path / "hist").read_text()  # history kept


@pytest.mark.wall_clock
def test_console_reads_commands_from_a_pipe():
    proc = subprocess.run([*CLI, "console", "--port", "sim://?runtime=cpython", "--history-file", os.devnull],
                          input="swim 0.5\nstatus\nwhat\nquit\n", capture_output=True, text=True, timeout=120,
                          cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr
    assert "swimming at 0.5 Hz" in proc.stdout and "unknown command 'what'" in proc.stdout
    assert proc.stdout.splitlines()[-1].startswith("left the console: IDLE"), proc.stdout


# -- Foxglove -------------------------------------------------------------------------------------------------
WELL_KNOWN = {"/tf": "foxglove.FrameTransform", "/fish": "foxglove.SceneUpdate", "/trajectory": "foxglove.SceneUpdate",
              "/heading_sample": "foxglove.PoseInFrame", "/log": "foxglove.Log"}


@pytest.fixture(scope="module")
def heading_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("log")
    spec = scenario.load("heading")
    spec["duration_s"] = 12.0
    spec["window_s"] = [2.0, 12.0]  # the figures' window inside the shortened run
    result = scenario.run(spec, out / "run", client=host_sdk.Fish)
    scenario.write_logs(result, out)
    return out / "heading.mcap", result


def test_mcap_log_is_one_pass_with_foxglove_schemas(heading_log):
    """Every channel is a Foxglove well-known schema (protobuf, decoded here with the descriptor the file
    carries) or JSON with a JSON schema that validates every message; log times never go back in file order."""
    from mcap.reader import make_reader

    path, result = heading_log
    seen: dict[str, int] = {}
    classes, validators = {}, {}
    last_ns = -1
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            assert message.log_time >= last_ns, f"{channel.topic} goes back in time"
            last_ns = message.log_time
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            if schema.encoding == "protobuf":
                assert schema.name.startswith("foxglove.") and WELL_KNOWN.get(channel.topic) == schema.name
                cls = classes.setdefault(schema.name, protobuf_class(schema.name, schema.data))
                decoded = cls.FromString(message.data)
                if schema.name == "foxglove.FrameTransform":
                    assert decoded.parent_frame_id in ("world", "fish")
            else:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json", channel.topic
                check = validators.setdefault(schema.id, jsonschema.Draft202012Validator(json.loads(schema.data)))
                check.validate(json.loads(message.data))
    assert set(WELL_KNOWN) <= set(seen), seen
    assert {"/fishlink/telemetry", "/fishlink/heading_sample", "/fishlink/heartbeat", "/ground_truth"} <= set(seen)
    assert seen["/fishlink/telemetry"] == len(result.telemetry) and seen["/tf"] >= 2 * 1100  # 100 Hz, two frames
    assert seen["/heading_sample"] == len(result.samples)


def test_log_plot_reads_mcap_and_csv_and_writes_beside_the_log(heading_log, tmp_path):
    path, _ = heading_log
    proc = run_cli("log", "plot", str(path))
    assert proc.returncode == 0, proc.stderr
    assert (path.parent / "heading.png").stat().st_size > 10_000  # beside the log, not in the current folder
    proc = run_cli("log", "plot", str(path.parent / "heading_truth.csv"), "--out", str(tmp_path / "csv"))
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "csv" / "heading.png").stat().st_size > 10_000
    blocked = tmp_path / "file"
    blocked.write_text("x")
    proc = run_cli("log", "plot", str(path), "--out", str(blocked / "sub"))
    assert proc.returncode == 1 and "cannot write the plots" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr


class FoxgloveClient:
    """A Foxglove WebSocket protocol client (subprotocol foxglove.sdk.v1): advertisements, subscriptions,
    binary message frames (opcode 1: subscription id, log time, payload)."""

    def __init__(self, url: str):
        import websocket

        self.ws = websocket.create_connection(url, subprotocols=["foxglove.sdk.v1"], timeout=10)
        self.channels: dict[int, dict] = {}
        self.subscriptions: dict[int, dict] = {}

    def read_advertisements(self, topics: set[str], timeout_s: float = 10) -> None:
        deadline = time.monotonic() + timeout_s
        while not topics <= {c["topic"] for c in self.channels.values()}:
            assert time.monotonic() < deadline, f"advertised only {sorted(c['topic'] for c in self.channels.values())}"
            frame = self.ws.recv()
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    self.channels.update({c["id"]: c for c in op["channels"]})

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for k, topic in enumerate(topics):
            channel = next(c for c in self.channels.values() if c["topic"] == topic)
            self.subscriptions[k + 1] = channel
            subs.append({"id": k + 1, "channelId": channel["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, want: dict[str, int], timeout_s: float = 20) -> dict[str, list]:
        """Decoded messages until `want[topic]` of each have come."""
        got: dict[str, list] = {t: [] for t in want}
        deadline = time.monotonic() + timeout_s
        while any(len(got[t]) < n for t, n in want.items()):
            assert time.monotonic() < deadline, {t: len(v) for t, v in got.items()}
            frame = self.ws.recv()
            if isinstance(frame, bytes) and frame[0] == 1:
                sub = int.from_bytes(frame[1:5], "little")
                channel = self.subscriptions[sub]
                cls = protobuf_class(channel["schemaName"], base64.b64decode(channel["schema"]))
                got.setdefault(channel["topic"], []).append(cls.FromString(frame[13:]))
        return got

    def close(self) -> None:
        self.ws.close()


@pytest.mark.wall_clock
def test_foxglove_live_view_of_a_fish_driven_from_python():
    with host_sdk.connect("sim://") as fish:
        live = FoxgloveLive.start("127.0.0.1:0")
        client = None
        try:
            live.attach(fish)
            client = FoxgloveClient(live.url)
            client.read_advertisements({*WELL_KNOWN, "/fishlink/telemetry"})
            assert client.channels[next(i for i, c in client.channels.items() if c["topic"] == "/tf")][
                "schemaEncoding"] == "protobuf"
            client.subscribe(["/tf", "/fish"])
            time.sleep(0.3)  # the subscription reaches the server
            fish.swim(1.0)
            fish.wait(3.0)  # lockstep: sim time passes; every telemetry frame publishes the pose
            got = client.messages({"/tf": 2 * live.scene.counts["/tf"], "/fish": 1})  # every one of them
            _, x_m, y_m, _, _ = fish.sim.plant.pose()
        finally:
            if client is not None:
                client.close()
            live.close()
    world_fish = [m for m in got["/tf"] if m.child_frame_id == "fish"]
    assert world_fish and all(m.parent_frame_id == "world" for m in world_fish)
    assert world_fish[-1].translation.x == pytest.approx(x_m, abs=0.02)  # where the plant has it (ground truth)
    assert world_fish[-1].translation.y == pytest.approx(y_m, abs=0.02) and x_m > 0.1
    assert {e.id for e in got["/fish"][0].entities} == {"head", "tail"}


@pytest.mark.wall_clock
def test_sim_serve_serves_foxglove(tmp_path):
    served = Served(tmp_path, "--foxglove", "127.0.0.1:0")
    client = None
    try:
        url = served.stderr_line(r"Foxglove: open (ws://\S+)").group(1)
        client = FoxgloveClient(url)
        client.read_advertisements(set(WELL_KNOWN))
        client.subscribe(["/tf", "/trajectory"])
        got = client.messages({"/tf": 20, "/trajectory": 1})
        assert {m.child_frame_id for m in got["/tf"]} == {"fish", "tail"}
    finally:
        if client is not None:
            client.close()
        served.close()


def test_the_shipped_layout_is_the_generated_one_and_shows_our_topics():
    shipped = (ROOT / "host_sdk" / "foxglove_layout.json").read_text()
    assert shipped == layout_json(), "host_sdk/foxglove_layout.json is stale: python -m host_sdk.live"
    text = json.dumps(json.loads(shipped))
    for topic in ("/log", "/fishlink/telemetry.heading_mrad", "/fishlink/heading_sample.target_mrad",
                  "/fishlink/telemetry.load1_permille"):
        assert topic in text
    assert '"panelType": "ThreeDee"' in text and '"followTf": "fish"' in text


# -- rough edges -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args,option", [
    (["swim", "--port", "sim://", "--freq-hz", "nan"], "--freq-hz"),
    (["swim", "--port", "sim://", "--freq-hz", "1", "--for", "inf"], "--for"),
    (["heading", "--port", "sim://", "--target-deg", "nan"], "--target-deg"),
    (["turn", "--port", "sim://", "--theta2-deg", "-inf"], "--theta2-deg"),
    (["status", "--port", "sim://", "--timeout-s", "nan"], "--timeout-s"),
    (["params", "--port", "sim://", "--set", "HDG_KP=nan"], "--set"),
    (["sim", "imu", "--link", "/tmp/x", "--heading-deg", "nan"], "--heading-deg"),
    (["model", "torque", "--freq-hz", "nan"], "--freq-hz"),
])
def test_nan_or_inf_for_a_numeric_option_is_a_one_line_error_naming_it(args, option):
    proc = run_cli(*args)
    assert proc.returncode == 2 and option in proc.stderr and "finite" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "internal error" not in proc.stderr


def test_sdk_arguments_nan_or_inf_raise_value_errors_naming_them():
    with host_sdk.connect("sim://?runtime=cpython") as fish:
        for call, name in [(lambda: fish.swim(math.nan), "freq_hz"), (lambda: fish.turn(math.inf, 1.0), "theta2"),
                           (lambda: fish.hold_heading(math.nan, 1.0), "target_rad"),
                           (lambda: fish.wait(math.nan), "seconds"),
                           (lambda: fish.wait_until(lambda f: True, math.inf), "timeout_s"),
                           (lambda: fish.params.set("HDG_KP", math.nan), "HDG_KP")]:
            with pytest.raises(ValueError, match=name):
                call()
    with pytest.raises(ValueError, match="timeout_s"):
        host_sdk.connect("sim://", timeout_s=math.nan)


def test_one_frequency_limit_the_fishs_own():
    """The SDK checks the fish's FREQ_MAX (its parameter; by default the paper's 1 Hz, about what two XC430s turn
    under the tail's load: 0.94 Hz with the fitted plant, whose peak load is the paper's 0.92 N m + 14 %), and
    TELEMETRY's achieved frequency says what the tail really does, not what was commanded."""
    import numpy as np

    with host_sdk.connect("sim://") as fish:
        limit = fish.freq_max_hz()
        assert limit == pytest.approx(1.0)
        with pytest.raises(ValueError, match="FREQ_MAX 1 Hz"):
            fish.swim(1.1)
        fish.swim(limit)
        fish.wait(6.0)
        achieved = []
        fish.on("TELEMETRY", lambda m: achieved.append(m.si("freq_meas_mhz")))
        fish.wait(4.0)
        truth = fish.truth()
        w = truth["t"] > truth["t"][-1] - 4.0
        turns = (np.unwrap(truth["theta1"][w])[-1] - np.unwrap(truth["theta1"][w])[0]) / (2 * np.pi)
        real_hz = turns / (truth["t"][w][-1] - truth["t"][w][0])
        assert 0.85 * limit < real_hz < limit  # the servos slow under the load: below the command
        assert float(np.median(achieved)) == pytest.approx(real_hz, rel=0.02)  # measured, not commanded
        fish.params.set("FREQ_MAX", 1.5)
        fish.swim(1.4)  # the new limit, as the fish has it now
    proc = run_cli("swim", "--port", "sim://?runtime=cpython", "--freq-hz", "1.5")
    assert proc.returncode == 2 and "FREQ_MAX 1 Hz" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_sim_url_booleans_are_strict():
    from hil_sim.transport import parse_url

    assert parse_url("sim://?realtime=false")["realtime"] is False
    assert parse_url("sim://?realtime=0")["realtime"] is False
    assert parse_url("sim://?realtime=true")["realtime"] is True
    with pytest.raises(ValueError, match="realtime 'maybe' is not a boolean"):
        parse_url("sim://?realtime=maybe")


@pytest.mark.wall_clock
def test_link_never_deletes_a_regular_file(tmp_path):
    from hil_sim.pty import LinkPathError, PtyLink

    precious = tmp_path / "thesis.tex"
    precious.write_text("four years")
    for command in (["sim", "bus"], ["sim", "imu"], ["sim", "serve"]):
        proc = run_cli(*command, "--link", str(precious))
        assert proc.returncode == 2 and "not replacing it" in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
    assert precious.read_text() == "four years"
    with pytest.raises(LinkPathError):
        PtyLink(tmp_path)  # a folder neither
    stale = tmp_path / "ttyOLD"
    stale.symlink_to("/dev/pts/999999")  # a link of ours whose pty is gone: replaced
    with PtyLink(stale) as pty:
        assert os.readlink(stale) == pty.slave_path
    assert not stale.exists() and not stale.is_symlink()  # and removed on close


def test_bare_crankfish_prints_help_and_sim_run_help_lists_every_scenario():
    proc = run_cli()
    assert proc.returncode == 0 and proc.stdout.startswith("Usage: crankfish") and "console" in proc.stdout
    proc = run_cli("sim", "run", "--help")
    names = sorted(p.stem for p in (ROOT / "hil_sim" / "scenarios").glob("*.json"))
    flat = " ".join(proc.stdout.split())
    assert proc.returncode == 0 and all(name in flat for name in names), (names, proc.stdout)


def test_params_save_confirms_and_sim_params_is_a_table():
    proc = run_cli("params", "--port", "sim://?runtime=cpython", "--set", "HDG_KP=2.5", "--save")
    assert proc.returncode == 0 and "HDG_KP = 2.5" in proc.stderr and re.search(r"saved \d+ parameters", proc.stderr)
    rows = proc.stdout.splitlines()
    assert rows[0].split() == ["name", "value", "unit", "range", "default"]
    hdg = next(r for r in rows if r.startswith("HDG_KP "))
    assert hdg.split()[1] == "2.5" and " .. " in hdg
    proc = run_cli("sim", "params")
    lines = proc.stdout.splitlines()
    at = lines[0].index("range")
    assert all(line[at - 2:at] == "  " and line[at] != " " for line in lines[1:]), proc.stdout  # one column


def test_socket_url_without_a_host_or_port_is_one_line():
    proc = run_cli("status", "--port", "socket://nohost.invalid:5000")
    assert proc.returncode == 1 and "no host 'nohost.invalid'" in proc.stderr
    proc = run_cli("status", "--port", "socket://nohost")
    assert proc.returncode == 2 and "socket://HOST:PORT" in proc.stderr
    for p in (proc,):
        assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


@pytest.mark.wall_clock
def test_the_unix_port_runs_the_example_config_against_sim_serve(tmp_path):
    """firmware_py/boards/unix_sim_serve.json, with its folder moved to this test's, is what `sim serve
    --firmware-dir` writes; the firmware on the real unix port runs with it and swims."""
    from firmware_py.boot import check_config

    from .helpers import micropython_exe

    example = json.loads((ROOT / "firmware_py" / "boards" / "unix_sim_serve.json").read_text())
    assert check_config(example) is None
    folder = tmp_path / "fw"
    folder.mkdir()
    served = Served(tmp_path, "--firmware-dir", str(folder))
    firmware = None
    try:
        written = json.loads((folder / "board.json").read_text())
        moved = json.loads(json.dumps(example).replace("/tmp/crankfish-fish", str(folder)))
        assert {k: moved[k] for k in written} == written  # the example is what sim serve writes
        (tmp_path / "board.json").write_text(json.dumps(moved))
        firmware = subprocess.Popen([micropython_exe(), "-X", "heapsize=512K", "-m", "firmware_py", "--config",
                                     str(tmp_path / "board.json")], cwd=str(ROOT), stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT)
        with host_sdk.connect(str(served.link), timeout_s=20) as fish:
            fish.swim(1.0)
            fish.wait(2.0)
            assert fish.last_telemetry.enum_name("mode") == "SYMMETRIC" and fish.last_telemetry.freq_meas_mhz > 500
            fish.stop()
    finally:
        served.close()
        if firmware is not None:
            firmware.kill()
            firmware.communicate(timeout=10)


def test_every_crankfish_command_in_the_readme_exists_with_its_options():
    """The README's command lines name real commands and options (what a new user copies)."""
    import shlex

    import click

    from host_sdk.cli import cli

    text = (ROOT / "README.md").read_text()
    assert ". .venv/bin/activate" in text  # the lists say how `crankfish` gets on the path
    blocks = re.findall(r"```sh\n(.*?)```", text, re.S)
    checked = 0
    for block in blocks:
        for raw in block.splitlines():
            line = raw.split("  #", 1)[0].split(" & ", 1)[0].rstrip(" &").strip()
            if not line.startswith("crankfish "):
                continue
            words = shlex.split(line.replace("|", " "))[1:]
            command: click.Command = cli
            while isinstance(command, click.Group) and words and words[0] in command.commands:
                command = command.commands[words.pop(0)]
            assert not isinstance(command, click.Group), f"README: {line!r} names no command"
            options = {opt for p in command.params for opt in p.opts}
            for word in words:
                if word.startswith("--"):
                    assert word.split("=")[0] in options, f"README: {line!r}: no option {word}"
            checked += 1
    assert checked >= 25, checked


# -- a link that comes back (issue 36 item 12) -----------------------------------------------------------------
def _restart_later(tmp_path: Path, delay_s: float, into: list) -> threading.Thread:
    """A new `sim serve` on the same link path after delay_s (a board reset re-enumerating its USB serial)."""
    def start() -> None:
        time.sleep(delay_s)
        into.append(Served(tmp_path))

    thread = threading.Thread(target=start, daemon=True)
    thread.start()
    return thread


@pytest.mark.wall_clock
def test_the_sdk_reconnects_when_the_port_vanishes_and_comes_back(tmp_path):
    """The port went away and came back: the SDK raised LinkError ("device reports readiness to read but
    returned no data") and stayed dead. connect(..., reconnect=True) opens it again and waits for the fish."""
    first = Served(tmp_path)
    again: list = []
    events: list = []
    try:
        with host_sdk.connect(str(first.link), reconnect=30) as fish:
            fish.on_link(lambda event, detail: events.append((event, detail)))
            fish.wait(1.0)
            first.close()  # the port vanishes
            thread = _restart_later(tmp_path, 1.0, again)
            fish.wait_until(lambda f: f.reconnects >= 1, timeout_s=40)
            thread.join(timeout=30)
            count = fish.telemetry_count
            fish.wait(1.0)
            assert fish.telemetry_count > count + 5  # telemetry flows again
    finally:
        for s in again:
            s.close()
    assert [e for e, _ in events] == ["lost", "back"], events
    assert "rebooted" in events[1][1] and "IDLE" in events[1][1]


@pytest.mark.wall_clock
def test_an_attached_swim_says_link_lost_reconnecting_and_comes_back(tmp_path):
    """`crankfish swim --for` died with "internal error: LinkError" when the port vanished."""
    first = Served(tmp_path)
    again: list = []
    try:
        proc = subprocess.Popen([*CLI, "swim", "--port", str(first.link), "--freq-hz", "1", "--for", "12"],
                                cwd=str(ROOT), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(3.0)
        first.close()
        thread = _restart_later(tmp_path, 1.0, again)
        out, err = proc.communicate(timeout=90)
        thread.join(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        for s in again:
            s.close()
    text = out + err
    assert "link lost: " in text and "reconnecting" in text and "link back: IDLE" in text, text
    assert "internal error" not in text and proc.returncode == 0, text
    assert "stopped after 12 s" in text, text
