"""Signed fishlink end to end: a keyed fish (the firmware under MicroPython, in lockstep SIL) refuses every
frame of a hostile client on the same link (unsigned, another key, a flipped signature bit, a recorded SWIM
replayed after a STOP, a frame from before a reboot) while the key holder keeps control; provisioning and key
change; a keyed `sim serve` over socket://; signed and unsigned fish side by side; the CLI."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import threading
import time

import pytest

import host_sdk
from hil_sim.sil import LockstepSil
from protocol import fishlink

from .test_cli import run_cli

KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))


def _acks(sil):
    return {a.token: a for a in sil.messages("COMMAND_ACK")}


def _last_telemetry(sil):
    return sil.messages("TELEMETRY")[-1]


def test_a_hostile_client_is_refused_and_counted_while_the_key_holder_keeps_control(tmp_path):
    work = tmp_path / "fish"
    host = fishlink.Signer(KEY, link_id=1)
    with LockstepSil(work, fish_key=KEY, host_signer=host) as sil:
        sil.run_until(1.2)
        assert sil.messages("HEARTBEAT")[-1].enum_name("auth") == "KEYED"
        assert {m.auth for m in sil.messages()} == {"VERIFIED"}  # the fish signs everything it sends
        swim = {"token": 10, "command": "SWIM", "freq_mhz": 1000}
        hostile = [
            fishlink.encode("COMMAND", seq=1, **swim),  # unsigned
            fishlink.encode("COMMAND", seq=2, signer=fishlink.Signer(OTHER, 1), **{**swim, "token": 11}),
            fishlink.encode("PARAM_SET", seq=3, signer=fishlink.Signer(OTHER, 7), token=12, index=-1,
                            name="FS_LINK_MS", value_milli=60_000_000),  # the FS_LINK_MS = 60 s
        ]
        flipped = bytearray(fishlink.encode("COMMAND", seq=4, signer=fishlink.Signer(KEY, 1), **{**swim, "token": 13}))
        flipped[-1] ^= 0x10
        hostile.append(bytes(flipped))
        for frame in hostile:
            sil.send(frame)
        sil.run_until(2.0)
        acks = _acks(sil)
        assert not {10, 11, 12, 13} & set(acks) and _last_telemetry(sil).mode == 0  # nothing acted on
        assert _last_telemetry(sil).auth_rejected == 4
        # the key holder swims, stops; its recorded SWIM replayed after the STOP is refused
        recorded = sil.host_frame("COMMAND", token=20, command="SWIM", freq_mhz=1000)
        sil.send(recorded)
        sil.run_until(3.0)
        assert _acks(sil)[20].result == 0 and _last_telemetry(sil).mode == 1
        sil.send(sil.host_frame("COMMAND", token=21, command="STOP"))
        sil.run_until(3.5)
        sil.send(recorded)
        sil.send(recorded)
        sil.run_until(6.5)
        assert _acks(sil)[21].result == 0 and [a.token for a in sil.messages("COMMAND_ACK")].count(20) == 1
        t = _last_telemetry(sil)
        assert t.mode == 0 and t.auth_rejected == 6
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        assert any(x.startswith("refused ") and "unsigned" in x for x in texts), texts
        # the parameter the hostile client tried to change is untouched
        sil.send(sil.host_frame("PARAM_GET", token=22, index=-1, name="FS_LINK_MS"))
        sil.run_until(7.0)
        assert [m.value_milli for m in sil.messages("PARAM_VALUE") if m.token == 22] == [3_000_000]
    # after a reboot: a frame from before it is refused, a new one from the key holder accepted
    with LockstepSil(work, host_signer=fishlink.Signer(KEY, link_id=1)) as sil:  # the key file is on the "board"
        sil.run_until(1.2)
        sil.send(recorded)
        sil.run_until(2.0)
        assert 20 not in _acks(sil) and _last_telemetry(sil).auth_rejected == 1
        sil.send(sil.host_frame("COMMAND", token=30, command="SWIM", freq_mhz=1000))
        sil.run_until(2.5)
        assert _acks(sil)[30].result == 0


def test_the_key_never_leaves_the_fish(tmp_path):
    with LockstepSil(tmp_path, fish_key=KEY, host_signer=fishlink.Signer(KEY, 1)) as sil:
        sil.run_until(1.2)
        sil.send(sil.host_frame("PARAM_LIST", token=1))
        sil.send(sil.host_frame("PARAM_STORE", token=2, action="SAVE"))
        sil.run_until(2.5)
        values = [v for m in sil.messages() for v in m.fields.values()]
    assert len(sil.messages("PARAM_VALUE")) > 10 and not sil.messages("KEY_SET")
    assert not [v for v in values if isinstance(v, (bytes, bytearray))]  # no message from the fish carries bytes
    assert not [v for v in values if isinstance(v, str) and KEY.hex()[:8] in v.lower()]
    for name in ("params.json", "crankfish_link.json"):
        text = (tmp_path / name).read_bytes()
        assert KEY not in text and KEY.hex().encode() not in text


def test_a_key_file_that_is_not_a_key_locks_the_link(tmp_path):
    (tmp_path / "crankfish.key").write_bytes(b"short")
    with LockstepSil(tmp_path, host_signer=fishlink.Signer(KEY, 1)) as sil:
        sil.run_until(1.2)
        sil.send(sil.host_frame("COMMAND", token=1, command="SWIM", freq_mhz=1000))
        sil.run_until(2.0)
        assert sil.messages("HEARTBEAT")[-1].enum_name("auth") == "LOCKED" and 1 not in _acks(sil)
        assert any(m.severity == 2 and "key file" in m.text for m in sil.messages("STATUS_TEXT"))
    assert (tmp_path / "crankfish.key.bad").exists()


def test_provisioning_key_change_and_removal_through_the_sdk(tmp_path):
    with host_sdk.connect("sim://", key=KEY, allow_unsigned=True) as fish:
        assert fish.heartbeat.enum_name("auth") == "NONE"
        fish.install_key(KEY)  # a fish without a key takes it as is
        fish.wait(1.5)
        assert fish.heartbeat.enum_name("auth") == "KEYED" and fish.heartbeat.auth == "VERIFIED"
        fish.install_key(OTHER)  # wrapped with KEY, signed with KEY; from the ACK on the link uses OTHER
        fish.swim(1.0)
        fish.wait(1.0)
        assert fish.last_telemetry.auth == "VERIFIED" and fish.last_telemetry.mode == 1
        # a frame signed with the old key no longer counts
        before = fish.last_telemetry.auth_rejected
        fish.link.send_bytes(fishlink.encode("COMMAND", seq=0, signer=fishlink.Signer(KEY, 9), token=99,
                                             command="STOP"))
        fish.wait(0.5)
        assert fish.last_telemetry.mode == 1 and fish.last_telemetry.auth_rejected == before + 1
        refused = fish.auth_refused
        fish.remove_key()
        fish.wait(1.5)
        assert fish.heartbeat.enum_name("auth") == "NONE"
        assert fish.auth_refused == refused  # the unsigned frames after the ACK, in its read too, are the fish's
        fish.stop()


def test_signed_and_unsigned_fish_side_by_side(tmp_path):
    key_file = tmp_path / "fish.key"
    key_file.write_bytes(KEY)
    keyed_url = f"sim://?key={key_file}"
    with host_sdk.connect(keyed_url, key=key_file) as keyed, host_sdk.connect("sim://") as plain:
        keyed.swim(1.0)
        plain.swim(0.8)
        keyed.wait(1.0)
        plain.wait(1.0)
        assert (keyed.last_telemetry.mode, keyed.last_telemetry.auth) == (1, "VERIFIED")
        assert (plain.last_telemetry.mode, plain.last_telemetry.auth) == (1, "UNSIGNED")
    with pytest.raises(host_sdk.FishAuthError, match="does not sign"):
        host_sdk.connect("sim://", key=KEY).close()
    with host_sdk.connect(keyed_url) as watcher:  # no key: it can watch, not command
        watcher.wait(0.5)
        assert watcher.last_telemetry is not None
        with pytest.raises(host_sdk.FishAuthError, match="KEYED"):
            watcher.swim(1.0)
    with pytest.raises(host_sdk.FishAuthError, match="bad signature"):
        with host_sdk.connect(keyed_url, key=OTHER) as wrong:
            wrong.wait(1.0)


def test_key_generate_is_private_and_never_overwrites(tmp_path):
    path = tmp_path / "k.key"
    proc = run_cli("key", "generate", str(path))
    assert proc.returncode == 0, proc.stderr
    assert len(path.read_bytes()) == 32 and stat.S_IMODE(path.stat().st_mode) == 0o600
    first = path.read_bytes()
    proc = run_cli("key", "generate", str(path))
    assert proc.returncode == 1 and "exists" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert path.read_bytes() == first
    bad = tmp_path / "bad.key"
    bad.write_text("not a key")
    proc = run_cli("status", "--port", "sim://", "--key", str(bad))
    assert proc.returncode == 2 and "not a key" in proc.stderr and "Traceback" not in proc.stderr


class _TcpBridge:
    """socat's job (TCP-LISTEN to a pty), for a machine without socat."""

    def __init__(self, pty_path: str):
        self.server = socket.socket()
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.fd = os.open(pty_path, os.O_RDWR | os.O_NOCTTY)
        import tty

        tty.setraw(self.fd)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        import select

        self.server.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            with conn:
                while not self._stop.is_set():
                    ready, _, _ = select.select([conn, self.fd], [], [], 0.1)
                    if conn in ready:
                        data = conn.recv(4096)
                        if not data:
                            break
                        os.write(self.fd, data)
                    if self.fd in ready:
                        conn.sendall(os.read(self.fd, 4096))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        self.server.close()
        os.close(self.fd)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.wall_clock
def test_a_keyed_sim_serve_driven_over_a_socket(tmp_path):
    """`crankfish sim serve --key` on a pty, bridged to TCP by socat (the usual way to put a serial fish on a
    network), driven by the CLI and the SDK over socket://: the key holder commands it, a client without the key
    or with another cannot."""
    key_file = tmp_path / "fish.key"
    assert run_cli("key", "generate", str(key_file)).returncode == 0
    link = tmp_path / "fish0"
    serve = subprocess.Popen([sys.executable, "-m", "host_sdk.cli", "sim", "serve", "--link", str(link), "--key",
                              str(key_file)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bridge = socat = None
    try:
        deadline = time.monotonic() + 20
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert link.exists(), serve.stderr.read() if serve.poll() is not None else "no link"
        if shutil.which("socat"):
            port = _free_port()
            socat = subprocess.Popen(["socat", f"TCP-LISTEN:{port},bind=127.0.0.1,reuseaddr,fork",
                                      f"FILE:{os.path.realpath(link)},raw,echo=0"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            time.sleep(0.5)
        else:
            bridge = _TcpBridge(os.path.realpath(link))
            port = bridge.port
        url = f"socket://127.0.0.1:{port}"
        proc = run_cli("swim", "--port", url, "--key", str(key_file), "--freq-hz", "1", "--for", "1.5")
        assert proc.returncode == 0 and proc.stdout.startswith("SYMMETRIC"), proc.stdout + proc.stderr
        env_proc = subprocess.run([sys.executable, "-m", "host_sdk.cli", "stop", "--port", url],
                                  env={**os.environ, "CRANKFISH_KEY": str(key_file)}, capture_output=True, text=True,
                                  timeout=60)
        assert env_proc.returncode == 0, env_proc.stderr
        proc = run_cli("swim", "--port", url, "--freq-hz", "1")
        assert proc.returncode == 1 and "KEYED" in proc.stderr and "Traceback" not in proc.stderr
        with host_sdk.connect(url, key=key_file, link_id=2) as fish:
            fish.wait(1.0)
            assert fish.last_telemetry.mode == 0 and fish.last_telemetry.auth == "VERIFIED"
    finally:
        if socat is not None:
            socat.terminate()
            socat.wait(timeout=10)
        if bridge is not None:
            bridge.close()
        serve.send_signal(signal.SIGTERM)
        serve.communicate(timeout=20)
    assert serve.returncode == 0


def test_a_keyed_firmware_cycle_runs_under_micropython():
    """The keyed cycle (every frame the fish sends signed with hashlib's SHA-256) on the real unix port."""
    from .helpers import run_micropython

    proc = run_micropython("-m", "firmware_py.selftest_cycle", "300", "keyed", heapsize="512K")  # as the unkeyed run
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = dict(line.split(" ", 1) for line in proc.stdout.splitlines() if " " in line)
    assert lines["keyed"] == "1" and lines["mode"].startswith("1 faults 0")


def test_key_install_and_remove_from_the_cli(tmp_path):
    new, old = tmp_path / "new.key", tmp_path / "old.key"
    new.write_bytes(OTHER)
    old.write_bytes(KEY)
    proc = run_cli("key", "install", "--port", "sim://", "--key", str(new))  # a fish without a key
    assert proc.returncode == 0 and "signed with" in proc.stdout, proc.stderr
    proc = run_cli("key", "install", "--port", f"sim://?key={old}", "--key", str(new), "--old-key", str(old))
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("key", "install", "--port", f"sim://?key={old}", "--key", str(new))  # without the old key
    assert proc.returncode == 1 and "KEYED" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = run_cli("key", "remove", "--port", f"sim://?key={old}", "--key", str(old))
    assert proc.returncode == 0 and "removed" in proc.stdout, proc.stderr
    proc = run_cli("key", "remove", "--port", f"sim://?key={old}", "--key", str(new))  # the wrong key
    assert proc.returncode == 1 and "bad signature" in proc.stderr and "Traceback" not in proc.stderr


def test_a_recording_of_a_keyed_fish_is_not_taken_for_the_fish():
    """Frames recorded from a keyed fish, played to a new host session: every signature is good, but none is
    newer than the host's signed heartbeat, so connect refuses it."""
    from host_sdk import transports

    old = fishlink.Signer(KEY, fishlink.FISH_LINK_ID, clock=lambda: 10_000)
    recording = [fishlink.encode("HEARTBEAT", seq=k, sender="FISH", signer=old, spec_version_major=fishlink.VERSION[0],
                                 spec_version_minor=fishlink.VERSION[1], spec_hash=fishlink.SPEC_HASH, auth="KEYED")
                 for k in range(40)]
    player = transports.open_link("loop://recording", side="FISH", heartbeat=False)
    stop = threading.Event()

    def play():
        for frame in recording:
            if stop.wait(0.05):
                return
            player.send_bytes(frame)

    thread = threading.Thread(target=play, daemon=True)
    try:
        host_link = transports.open_link("loop://recording", signer=fishlink.Signer(KEY, 1))
        thread.start()
        with pytest.raises(host_sdk.FishAuthError, match="a recording, not a live fish"):
            host_sdk.client.Fish(host_link, timeout_s=1.0, key=KEY)
    finally:
        stop.set()
        thread.join(timeout=5)
        host_link.close()
        player.close()


def test_frames_signed_with_the_new_key_in_the_ack_s_read_verify_during_a_key_change():
    """The fish signs its KEY_SET ACK with the old key and what follows with the new one; both may come in one
    read, decoded before the host switches keys. While a change is under way (framer.next_key) a frame that fails
    the current key is tried with the next one; without one it stays BAD_SIGNATURE (the SDK then raises)."""
    old = fishlink.Signer(KEY, link_id=0)
    new = fishlink.Signer(OTHER, link_id=0)
    read = (fishlink.encode("COMMAND_ACK", seq=1, signer=old, token=7, result="ACCEPTED")
            + fishlink.encode("TELEMETRY", seq=2, signer=new, mode="SYMMETRIC"))
    stream = fishlink.LinkStream(key=KEY)
    assert [m.auth for m in stream.feed(read)] == ["VERIFIED", "BAD_SIGNATURE"]
    stream = fishlink.LinkStream(key=KEY)
    stream.decoder.framer.next_key = OTHER
    assert [m.auth for m in stream.feed(read)] == ["VERIFIED", "VERIFIED"]
    forged = fishlink.encode("TELEMETRY", seq=3, signer=fishlink.Signer(bytes(32), link_id=0), mode="SYMMETRIC")
    assert [m.auth for m in stream.feed(forged)] == ["BAD_SIGNATURE"]  # neither key: still refused


def test_the_unsigned_frames_after_a_key_removal_ack_in_its_read_are_taken():
    """The fish acknowledges KEY_SET REMOVE (signed) and sends unsigned from then on; when both come in one read,
    the SDK takes the unsigned frames after the ACK (it refused and counted them before, as if forged)."""
    import threading

    from host_sdk import transports

    fish_end = transports.open_link("loop://remove", side="FISH", signer=fishlink.Signer(KEY, link_id=0))
    stop = threading.Event()
    beat = dict(spec_version_major=fishlink.VERSION[0], spec_version_minor=fishlink.VERSION[1],
                spec_hash=fishlink.SPEC_HASH, mode="IDLE")

    def play_the_fish():
        keyed = True
        k = 0
        while not stop.is_set():
            if keyed and k % 10 == 0:
                fish_end.send("HEARTBEAT", auth="KEYED", **beat)
            k += 1
            for msg in fish_end.poll(0.02):
                if msg.name == "KEY_SET":  # the ACK, signed, and the first unsigned frame: one write, one read
                    ack = fishlink.encode("COMMAND_ACK", seq=1, signer=fish_end.signer, token=msg.token,
                                          request_msg_id=msg_id, command=0, result="ACCEPTED")
                    unsigned = fishlink.encode("HEARTBEAT", seq=2, sender="FISH", auth="NONE", **beat)
                    fish_end.send_bytes(ack + unsigned)
                    keyed = False

    msg_id = fishlink.MESSAGES["KEY_SET"]["id"]
    player = threading.Thread(target=play_the_fish, daemon=True)
    player.start()
    try:
        with host_sdk.connect("loop://remove", timeout_s=2.0, key=KEY) as fish:
            assert fish.heartbeat.enum_name("auth") == "KEYED"
            fish.remove_key()
            assert fish.auth_refused == 0 and fish.heartbeat.enum_name("auth") == "NONE"
    finally:
        stop.set()
        player.join(timeout=2)
        fish_end.close()


# -- issue 36 item 8: a key holder's clock, evicted link ids, a flood ahead of STOP ------------------------------
YEAR_TS = 365 * 24 * 3600 * 100_000  # a year in timestamp units (10 us)


def test_a_key_holder_a_year_ahead_is_refused_and_locks_nobody_out(tmp_path):
    """One key holder's timestamp a year ahead dragged the fish's clock along: every new link id was refused
    after it, across reboots, and the SDK said only "no acknowledgement"."""
    with LockstepSil(tmp_path, fish_key=KEY, host_signer=fishlink.Signer(KEY, link_id=1)) as sil:
        sil.run_until(1.2)
        sil.send(sil.host_frame("COMMAND", token=1, command="SWIM", freq_mhz=1000))  # the fish's clock set
        sil.run_until(2.0)
        ahead = fishlink.Signer(KEY, link_id=2, clock=lambda: fishlink.wall_timestamp() + YEAR_TS)
        sil.send(fishlink.encode("COMMAND", seq=1, signer=ahead, token=2, command="STOP"))
        sil.run_until(3.0)
        assert 2 not in _acks(sil) and _last_telemetry(sil).mode == 1  # refused: still swimming
        later = fishlink.Signer(KEY, link_id=3)  # a second laptop with a good clock
        sil.send(fishlink.encode("COMMAND", seq=1, signer=later, token=3, command="STOP"))
        sil.run_until(7.5)
        assert _acks(sil)[3].result == 0
        texts = [m.text for m in sil.messages("STATUS_TEXT")]
        assert any("over 60 s ahead of the fish" in t for t in texts), texts


def test_a_frame_of_an_evicted_link_id_is_not_new(tmp_path):
    """After 8 newer link ids the fish forgot link 9, and its recorded SWIM (younger than the clock less 60 s)
    was taken as a new link's and acted on."""
    with LockstepSil(tmp_path, fish_key=KEY, host_signer=fishlink.Signer(KEY, link_id=1)) as sil:
        sil.run_until(1.2)
        nine = fishlink.Signer(KEY, link_id=9)
        recorded = fishlink.encode("COMMAND", seq=1, signer=nine, token=9, command="SWIM", freq_mhz=1000)
        sil.send(recorded)
        sil.run_until(2.0)
        sil.send(fishlink.encode("COMMAND", seq=2, signer=nine, token=10, command="STOP"))
        sil.run_until(2.5)
        for link_id in range(10, 18):  # eight more hosts: link 9 is forgotten
            sil.send(fishlink.encode("HEARTBEAT", seq=1, signer=fishlink.Signer(KEY, link_id=link_id),
                                     spec_version_major=fishlink.VERSION[0], spec_version_minor=fishlink.VERSION[1],
                                     spec_hash=fishlink.SPEC_HASH, sender="HOST"))
            sil.run_until(sil.sim_us / 1e6 + 0.05)
        sil.send(recorded)
        sil.run_until(4.0)
        assert [a.token for a in sil.messages("COMMAND_ACK")].count(9) == 1 and _last_telemetry(sil).mode == 0


@pytest.mark.parametrize("flood", [16, 40])
def test_a_bad_signature_flood_ahead_of_stop_does_not_drop_it(tmp_path, flood):
    """16 bad-signature frames ahead of the key holder's STOP in one cycle used the cycle's verifications up and
    the STOP was refused (at 4,000 bad frames/s no STOP of 6 was answered). STOP-shaped frames have a budget
    of their own."""
    with LockstepSil(tmp_path, fish_key=KEY, host_signer=fishlink.Signer(KEY, link_id=1)) as sil:
        sil.run_until(1.2)
        sil.send(sil.host_frame("COMMAND", token=1, command="SWIM", freq_mhz=1000))
        sil.run_until(2.0)
        forger = fishlink.Signer(OTHER, link_id=1)
        for k in range(flood):  # all delivered now: the fish reads them in one cycle
            sil.send(fishlink.encode("COMMAND", seq=k & 0xFF, signer=forger, token=100 + k, command="SWIM",
                                     freq_mhz=1000))
        sil.send(sil.host_frame("COMMAND", token=2, command="STOP"))
        sil.run_until(2.5)
        assert _acks(sil)[2].result == 0 and _last_telemetry(sil).mode == 0


def test_the_stop_byte_the_budget_looks_at_is_the_command_field():
    from firmware_py.link_auth import STOP_BYTE_AT

    frame = fishlink.encode("COMMAND", seq=1, token=0xFFFF, command="STOP", freq_mhz=0xFFFF)
    assert frame[STOP_BYTE_AT] == fishlink.ENUMS["CMD"]["STOP"]


def test_a_host_whose_clock_is_an_hour_behind_is_told_why_nothing_acts(tmp_path):
    """A host clock 1 h behind passed the liveness check, then every command timed out with no hint."""
    with host_sdk.connect("sim://", key=KEY, allow_unsigned=True) as fish:
        fish.install_key(KEY)
        fish.swim(1.0)  # the fish's clock is this host's (wall time)
        fish.link.sim.host_signer = fishlink.Signer(KEY, link_id=2,
                                           clock=lambda: fishlink.wall_timestamp() - 3600 * 100_000)
        with pytest.raises(host_sdk.FishTimeoutError, match=r"the fish's signing clock is 36\d\d s ahead of this"):
            fish.stop()


def test_a_keyed_fish_that_lost_its_signing_state_says_so(tmp_path):
    """crankfish_link.json deleted or truncated: the fish's clock starts again at 2015 and a recorded frame may
    act once; it gave no warning at all."""
    for name, content in (("deleted", None), ("truncated", b'{"clock": [1, 2')):
        work = tmp_path / name
        work.mkdir()
        if content is not None:
            (work / "crankfish_link.json").write_bytes(content)
        with LockstepSil(work, fish_key=KEY, host_signer=fishlink.Signer(KEY, 1)) as sil:
            sil.run_until(1.2)
            texts = [m.text for m in sil.messages("STATUS_TEXT")]
            sil.command("STOP", token=1)  # admitted, it acts: the state is saved before
            sil.run_until(1.5)
        assert "signing clock lost: replay possible; flash the key" in texts, (name, texts)
    with LockstepSil(tmp_path / "deleted", host_signer=fishlink.Signer(KEY, 1)) as sil:  # saved since: quiet
        sil.run_until(1.2)
        assert not any("signing clock lost" in m.text for m in sil.messages("STATUS_TEXT"))


def test_the_signing_state_is_kept_twice_so_one_lost_file_loses_nothing(tmp_path):
    """crankfish_link.json deleted or truncated turned replay protection off (a recorded SWIM acted after the
    reboot). Both copies are written at every save; the one left serves."""
    for damage in ("deleted", "truncated"):
        work = tmp_path / damage
        with LockstepSil(work, fish_key=KEY, host_signer=fishlink.Signer(KEY, link_id=1)) as sil:
            sil.run_until(1.2)
            recorded = sil.host_frame("COMMAND", token=1, command="SWIM", freq_mhz=1000)
            sil.send(recorded)
            sil.run_until(2.5)
            sil.command("STOP", token=2)
            sil.run_until(3.0)
            assert _acks(sil)[1].result == 0 and _acks(sil)[2].result == 0
        assert (work / "crankfish_link.json.b").exists()
        if damage == "deleted":
            (work / "crankfish_link.json").unlink()
        else:
            (work / "crankfish_link.json").write_bytes(b'{"clock": [1, 2')
        with LockstepSil(work, host_signer=fishlink.Signer(KEY, link_id=1)) as sil:
            sil.run_until(1.2)
            sil.send(recorded)  # the recording: refused, the copy knew its timestamp
            sil.run_until(2.0)
            texts = [m.text for m in sil.messages("STATUS_TEXT")]
            assert 1 not in _acks(sil) and _last_telemetry(sil).mode == 0, damage
        assert not any("signing clock lost" in t for t in texts), texts
        if damage == "truncated":
            assert any(t.startswith("crankfish_link.json: not valid JSON") for t in texts), texts
