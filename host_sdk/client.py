"""The host SDK's client: a connected fish over any transport (host_sdk.transports).

    import host_sdk
    with host_sdk.connect("sim://") as fish:          # firmware under MicroPython, plant, emulators
        fish.swim(freq_hz=1.0)
        fish.wait(10.0)                               # seconds of the fish's time
        fish.hold_heading(target_rad=-1.71, freq_hz=1.0)
        fish.wait_until(lambda f: abs(f.last_telemetry.heading_mrad + 1710) < 100, timeout_s=60)
        fish.params.set("HDG_KP", 2.5)

URLs: `/dev/ttyACM0`, `socket://host:port`, `rfc2217://host:port` (pyserial), `loop://NAME` (an in-process
pair, for tests) and `sim://?...` (a simulated fish; its options in hil_sim/transport.py and the README).
Every call that waits has a timeout and raises `FishTimeoutError`; a rejected command raises
`CommandRejectedError` with the firmware's reason; a firmware built from another protocol spec is refused at
connect (`SpecMismatchError`, naming both).

Signing (protocol/README.md 3.1): `connect(url, key=PATH_or_bytes, link_id=N)` signs every frame and checks
every frame of the fish; one with a bad signature or a replayed timestamp raises `FishAuthError`, and so does a
fish without a key, at connect, unless `allow_unsigned=True`. Without a key a keyed fish can be watched, not
commanded (commands raise `FishAuthError` at once: the fish would refuse them silently).

A link that fails (a board reset re-enumerates its USB serial, a bridge restarts) raises `LinkError`; with
`connect(url, reconnect=True)` (or a number of seconds) the waits open it again and wait for the fish instead,
`fish.on_link(callback)` hears "lost" and "back"; `fish.reconnect()` does it by hand. A command sent while the
link is down still raises: the fish did not get it.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from host_sdk import transports
from host_sdk.errors import (
    CommandRejectedError,
    FishAuthError,
    FishError,
    FishTimeoutError,
    LinkError,
    SpecMismatchError,
)
from protocol import fishlink, units

__all__ = ["CommandRejectedError", "Fish", "FishAuthError", "FishError", "FishParams", "FishTimeoutError",
           "SpecMismatchError", "connect", "load_key"]

REASONS = {v: k for k, v in fishlink.ENUMS["REASON"].items()}
RESULTS = {v: k for k, v in fishlink.ENUMS["RESULT"].items()}
_TIME_RESOLUTION_S = 1e-6  # what is left of a wait below this is no time at all (sim time is in whole us)
_STEP_S = 0.1  # a wait lets the fish's time pass in steps of this, handling its messages in between
RECONNECT_S = 60.0  # connect(reconnect=True): how long a lost link is tried again before it is given up
RETRY_S = 0.5  # a port that is not back is tried again this often


class FishParams:
    """The fish's parameter table, over the link: get, set, list, save."""

    def __init__(self, fish: Fish):
        self._fish = fish

    def get(self, name: str) -> float:
        return self._value(self._fish._request("PARAM_GET", "PARAM_VALUE", f"get {name}", index=-1, name=name))

    def set(self, name: str, value: float) -> float:
        """Set a parameter; returns the value the fish stored (what travels is milli-units: 2.00049 -> 2.0).
        ValueError naming it for a value that is not a finite number; CommandRejectedError with the fish's
        reason if it refuses."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name}: {value!r} is not a number")
        if not math.isfinite(value):
            raise ValueError(f"{name}: {value} is not a finite number")
        milli = int(round(value * 1000))
        if not -(2**31) <= milli < 2**31:
            raise ValueError(f"{name}: {value} is out of range")
        reply = self._fish._request("PARAM_SET", "PARAM_VALUE", f"set {name}", index=-1, name=name,
                                    value_milli=milli)
        stored = self._value(reply)
        if name == "FREQ_MAX":
            self._fish._freq_max_hz = float(stored)
        return stored

    def list(self) -> dict[str, dict[str, Any]]:
        token = self._fish._next_token()
        self._fish.link.send("PARAM_LIST", token=token)
        out: dict[str, dict[str, Any]] = {}
        count = None
        end = self._fish.link.now_s() + self._fish.timeout_s
        while count is None or len(out) < count:
            for msg in self._fish._pump(0.05):
                if msg.name == "PARAM_VALUE" and msg.token == token:
                    count = msg.count
                    out[msg.fields["name"]] = {"value": self._value(msg), "min": msg.min_milli / 1000,
                                               "max": msg.max_milli / 1000, "default": msg.default_milli / 1000,
                                               "unit": msg.unit}
            if self._fish.link.now_s() > end:
                raise FishTimeoutError(f"parameter list: {len(out)} of {count} after {self._fish.timeout_s} s")
        self._fish._replies = [m for m in self._fish._replies if m.token != token]  # taken: not left behind
        return out

    def save(self) -> None:
        token = self._fish._next_token()
        self._fish.link.send("PARAM_STORE", token=token, action="SAVE")
        self._fish._await_ack(token, "save parameters")

    @staticmethod
    def _value(msg: fishlink.Message) -> float:
        value = msg.value_milli / 1000
        return int(value) if msg.type == 1 else value


class Fish:
    """A connected fish. Use as a context manager; `close()` stops a simulated one."""

    def __init__(self, link: transports.Link, timeout_s: float = 5.0, key: bytes | None = None,
                 allow_unsigned: bool = False, reconnect: bool | float = False):
        """`reconnect`: when the link fails (the port vanished), reopen it and wait for the fish, up to
        RECONNECT_S seconds (or this many), instead of raising LinkError; on_link() callbacks hear of it."""
        self.link = link
        self.reconnect_s = (RECONNECT_S if reconnect is True else float(reconnect)) if reconnect else None
        self._reconnecting = False
        self._link_callbacks: list[Callable[[str, str], None]] = []
        self.reconnects = 0
        self.key = key
        self.allow_unsigned = allow_unsigned
        self.auth_refused = 0  # frames from the fish dropped by signing
        self.timeout_s = timeout_s
        self.params = FishParams(self)
        self.last_telemetry: fishlink.Message | None = None
        self.heartbeat: fishlink.Message | None = None
        self.heading_samples: list[fishlink.Message] = []
        self.status_texts: list[str] = []
        self._acks: dict[int, fishlink.Message] = {}
        self._replies: list[fishlink.Message] = []
        self._callbacks: dict[str, list[Callable[[fishlink.Message], None]]] = {}
        self._token = 0
        self.telemetry_count = 0  # TELEMETRY frames handled so far
        self.last_telemetry_s: float | None = None  # when the last one came (the link's clock)
        self._freq_max_hz: float | None = None  # the fish's FREQ_MAX parameter, read at the first command
        self._removing_key: int | None = None  # the token of a KEY_SET REMOVE waiting for its ACK
        self.fish_timestamp = -1  # the newest signing timestamp of the fish's frames (10 us units), -1 none
        self._wait_heartbeat()

    # -- plumbing ----------------------------------------------------------------------------------------
    def _next_token(self) -> int:
        self._token = (self._token + 1) & 0xFFFF
        return self._token

    # -- a link that comes back -------------------------------------------------------------------------
    def on_link(self, callback: Callable[[str, str], None]) -> None:
        """callback(event, detail) when the link is lost ("lost", why) and back ("back", the fish's state)."""
        self._link_callbacks.append(callback)

    def _emit(self, event: str, detail: str) -> None:
        for callback in self._link_callbacks:
            callback(event, detail)

    def reconnect(self, timeout_s: float = RECONNECT_S) -> None:
        """Open the link again and wait for the fish's heartbeat (a board reset re-enumerates its USB serial; the
        fish comes back from its boot): tried every RETRY_S; FishTimeoutError if it is not back in timeout_s."""
        reopen = getattr(self.link, "reopen", None)
        if reopen is None:
            raise LinkError("this link cannot be opened again")
        _seconds("timeout_s", timeout_s)
        end = time.monotonic() + timeout_s
        was, self._reconnecting = self._reconnecting, True
        try:
            while True:
                try:
                    reopen()
                    self.heartbeat = None
                    self._wait_heartbeat()
                    break
                except (LinkError, FishTimeoutError) as exc:
                    if time.monotonic() > end:
                        raise FishTimeoutError(f"the link did not come back within {timeout_s:g} s: {exc}") from None
                time.sleep(RETRY_S)
        finally:
            self._reconnecting = was
        self.reconnects += 1
        self.last_telemetry_s = self.link.now_s()  # silence is counted from the link's return
        hb = self.heartbeat
        self._emit("back", f"{hb.enum_name('mode')}, up {hb.uptime_ms / 1000:.1f} s"
                   + (" (it rebooted)" if hb.uptime_ms < 60_000 else ""))

    def _recover(self, exc: LinkError) -> bool:
        """A failed link while reconnect is on: reconnect (True), else False (the caller raises)."""
        if self.reconnect_s is None or self._reconnecting:
            return False
        self._emit("lost", str(exc))
        self.reconnect(self.reconnect_s)
        return True

    def _advance(self, seconds: float) -> None:
        """The link's time passes (reading meanwhile); a failed link is reconnected when reconnect is on."""
        try:
            self.link.advance(seconds)
        except LinkError as exc:
            if not self._recover(exc):
                raise

    def _pump(self, timeout_s: float) -> list[fishlink.Message]:
        try:
            msgs = self.link.poll(timeout_s)
        except LinkError as exc:
            if not self._recover(exc):
                raise
            return []
        bad = None
        if self.key is not None:
            kept = []
            for msg in msgs:
                if (msg.name == "COMMAND_ACK" and msg.token == self._removing_key and msg.auth == "VERIFIED"
                        and msg.result == 0):
                    self.allow_unsigned = True  # the key is gone: the next frames, in this read too, are unsigned
                unsigned_ok = self.allow_unsigned or (msg.name == "HEARTBEAT" and self.heartbeat is None)
                if msg.auth == "VERIFIED" or (msg.auth == "UNSIGNED" and unsigned_ok):  # connect judges that one
                    kept.append(msg)
                    continue
                self.auth_refused += 1
                if msg.auth in ("BAD_SIGNATURE", "REPLAYED") and bad is None:
                    bad = msg
            msgs = kept
        for msg in msgs:
            if msg.timestamp is not None and msg.timestamp > self.fish_timestamp:
                self.fish_timestamp = msg.timestamp
            if msg.name == "TELEMETRY":
                self.last_telemetry = msg
                self.telemetry_count += 1
                self.last_telemetry_s = self.link.now_s()
            elif msg.name == "HEARTBEAT":
                self.heartbeat = msg
            elif msg.name == "HEADING_SAMPLE":
                self.heading_samples.append(msg)
            elif msg.name == "STATUS_TEXT":
                self.status_texts.append(msg.text)
            elif msg.name == "COMMAND_ACK":
                self._acks[msg.token] = msg
            elif msg.name == "PARAM_VALUE":
                self._replies.append(msg)
            for callback in self._callbacks.get(msg.name, []):
                callback(msg)
        if bad is not None:
            why = "a bad signature (another key, or altered)" if bad.auth == "BAD_SIGNATURE" else \
                f"a replayed timestamp (link id {bad.link_id})"
            raise FishAuthError(f"a {bad.name} frame claiming to be the fish had {why}: not our fish, or someone "
                                "replaying it")
        return msgs

    def _drain(self) -> None:
        """Handle every message the link has now, without waiting."""
        for _ in range(1000):
            if not self._pump(0.0):
                return

    def _wait_heartbeat(self) -> None:
        end = self.link.now_s() + self.timeout_s
        while self.heartbeat is None:
            self._pump(0.05)
            if self.link.now_s() > end:
                raise FishTimeoutError(f"no heartbeat from the fish within {self.timeout_s} s")
        hb = self.heartbeat
        if self.key is not None and hb.fields["auth"] != fishlink.ENUMS["AUTH"]["KEYED"] and not self.allow_unsigned:
            raise FishAuthError(f"the fish does not sign (its heartbeat says auth {hb.enum_name('auth')}): install "
                                "the key with `crankfish key install`, or pass allow_unsigned=True")
        if hb.spec_hash != fishlink.SPEC_HASH:
            host = f"{fishlink.VERSION[0]}.{fishlink.VERSION[1]} (0x{fishlink.SPEC_HASH:08X})"
            raise SpecMismatchError(
                f"the fish speaks fishlink {hb.spec_version_major}.{hb.spec_version_minor} (spec hash "
                f"0x{hb.spec_hash:08X}), this host {host}: update one of them")
        self._check_live()

    def _check_live(self) -> None:
        """A keyed fish proves it is live, not a recording: after our signed HEARTBEAT at T0 (the fish moves its
        clock to any newer timestamp it accepts) a frame signed with a timestamp after T0 must come."""
        signer = getattr(self.link, "signer", None)
        if self.key is None or signer is None or self.heartbeat.fields["auth"] != fishlink.ENUMS["AUTH"]["KEYED"]:
            return
        self.link.send("HEARTBEAT", spec_version_major=fishlink.VERSION[0], spec_version_minor=fishlink.VERSION[1],
                       spec_hash=fishlink.SPEC_HASH, auth="KEYED")
        t0 = signer.last_timestamp
        end = self.link.now_s() + self.timeout_s
        while True:
            if any(m.timestamp is not None and m.timestamp > t0 for m in self._pump(0.05)):
                return
            if self.link.now_s() > end:
                raise FishAuthError(f"no frame from the fish newer than this host's signed heartbeat within "
                                    f"{self.timeout_s} s: a recording, not a live fish (or the fish refuses this "
                                    "host's timestamps: is its clock behind the one last used with this link id?)")

    def _clock_hint(self) -> str:
        """Why a keyed fish may refuse this host's frames in silence: its signing clock and this host's more than
        the new-link window (60 s) apart (it takes frames from behind its clock for replays, and refuses ones far
        ahead of it). '' when they agree or nothing tells."""
        signer = getattr(self.link, "signer", None)
        if signer is None or self.fish_timestamp < 0 or signer.last_timestamp < 0:
            return ""
        gap_s = (self.fish_timestamp - signer.last_timestamp) * fishlink.TS_UNIT_S
        window_s = fishlink.NEW_LINK_WINDOW * fishlink.TS_UNIT_S
        if gap_s > window_s:
            return (f" (the fish's signing clock is {gap_s:.0f} s ahead of this host's: it takes this host's frames "
                    "for replays; set this host's clock right, NTP)")
        if -gap_s > window_s:
            return (f" (this host's clock is {-gap_s:.0f} s ahead of the fish's signing clock, which refuses frames "
                    "over 60 s ahead of it: set this host's clock right, or the other host's the fish took its clock "
                    "from)")
        return ""

    def _await_ack(self, token: int, what: str) -> fishlink.Message:
        end = self.link.now_s() + self.timeout_s
        while token not in self._acks:
            self._pump(0.05)
            if self.link.now_s() > end:
                raise FishTimeoutError(f"{what}: no acknowledgement within {self.timeout_s} s{self._clock_hint()}")
        ack = self._acks.pop(token)
        if ack.result != 0:
            raise CommandRejectedError(what, RESULTS.get(ack.result, str(ack.result)),
                                       REASONS.get(ack.reason, str(ack.reason)), ack.detail)
        return ack

    def _request(self, message: str, reply: str, what: str, /, **fields: Any) -> fishlink.Message:
        """Send a request and wait for its `reply` (same token); an ACK refusing it raises with the reason."""
        self._check_can_command(what)
        token = self._next_token()
        self.link.send(message, token=token, **fields)
        end = self.link.now_s() + self.timeout_s
        while True:
            for msg in list(self._replies):
                if msg.name == reply and msg.token == token:
                    self._replies.remove(msg)
                    return msg
            if token in self._acks:
                self._await_ack(token, what)  # raises with the firmware's reason
            self._pump(0.05)
            if self.link.now_s() > end:
                raise FishTimeoutError(f"{what}: no answer within {self.timeout_s} s")

    def _check_can_command(self, what: str) -> None:
        hb = self.heartbeat
        if self.key is None and hb is not None and hb.fields["auth"] != fishlink.ENUMS["AUTH"]["NONE"]:
            raise FishAuthError(f"{what}: the fish is {hb.enum_name('auth')}: it takes only signed frames "
                                "(connect with key=, or --key FILE)")

    def _command(self, command: str, what: str, **fields: Any) -> None:
        self._check_can_command(what)
        token = self._next_token()
        self.link.send("COMMAND", token=token, command=command, **fields)
        self._await_ack(token, what)

    # -- commands -----------------------------------------------------------------------------------------------
    def swim(self, freq_hz: float) -> None:
        """Symmetric mode: straight swimming at freq_hz."""
        self._command("SWIM", f"swim {freq_hz} Hz", freq_mhz=self._freq_mhz(freq_hz))

    def turn(self, theta2_rad: float, freq_hz: float) -> None:
        """Asymmetric mode: motor 2 held at theta2_rad, motor 1 at freq_hz."""
        units.check_limit("theta2_rad", theta2_rad)
        self._command("TURN", f"turn {theta2_rad} rad", freq_mhz=self._freq_mhz(freq_hz),
                      theta2_mrad=units.to_wire("COMMAND", "theta2_mrad", theta2_rad))

    def hold_heading(self, target_rad: float, freq_hz: float) -> None:
        """Heading control to target_rad (CCW, rad) at freq_hz."""
        if isinstance(target_rad, bool) or not isinstance(target_rad, (int, float)) or not math.isfinite(target_rad):
            raise ValueError(f"target_rad: {target_rad!r} is not a finite number")
        wrapped = math.remainder(target_rad, 2 * math.pi)  # the fish wraps it too; the wire holds +-pi
        self._command("HOLD_HEADING", f"hold heading {target_rad} rad", freq_mhz=self._freq_mhz(freq_hz),
                      target_mrad=units.to_wire("COMMAND", "target_mrad", wrapped))

    def freq_max_hz(self) -> float:
        """The highest tail-beat frequency this fish accepts: its FREQ_MAX parameter (read once, and again
        whenever it is set through this client), or the spec's limit if it cannot be read."""
        if self._freq_max_hz is None:
            try:
                self._freq_max_hz = float(self.params.get("FREQ_MAX"))
            except FishError:  # watch-only (keyed fish, no key) or an old firmware: the spec's limit
                self._freq_max_hz = units.LIMITS["freq_hz"]["max"]
        return self._freq_max_hz

    def _freq_mhz(self, freq_hz: float) -> int:
        """A tail-beat frequency within the spec's limit and the fish's FREQ_MAX, as COMMAND.freq_mhz."""
        units.check_limit("freq_hz", freq_hz)
        limit = self.freq_max_hz()
        if round(freq_hz * 1000) > round(limit * 1000):
            raise ValueError(f"freq_hz: {freq_hz:g} is above this fish's FREQ_MAX {limit:g} Hz (what its servos "
                             "can turn; the parameter FREQ_MAX sets it)")
        return units.to_wire("COMMAND", "freq_mhz", freq_hz)

    def next_telemetry(self, timeout_s: float | None = None) -> fishlink.Message:
        """The first TELEMETRY frame that comes after this call (state after whatever was just done)."""
        limit = self.timeout_s if timeout_s is None else _seconds("timeout_s", timeout_s)
        seen = self.telemetry_count
        end = self.link.now_s() + limit
        while self.telemetry_count == seen:
            self._pump(0.05)
            if self.link.now_s() > end:
                raise FishTimeoutError(f"no telemetry within {limit} s")
        return self.last_telemetry

    def link_quality(self) -> dict[str, float]:
        """What the link lost: frames received, lost (sequence gaps), CRC errors, garbage bytes, frames refused by
        signing, and the share received (1.0 = nothing lost)."""
        stream = self.link.stream
        counters = stream.counters
        frames = counters.frames
        lost = stream.lost_frames
        return {"frames": frames, "lost": lost, "crc_errors": counters.crc_errors,
                "garbage_bytes": counters.garbage_bytes, "auth_refused": self.auth_refused,
                "received_share": frames / (frames + lost) if frames + lost else 1.0}

    def stop(self) -> None:
        self._command("STOP", "stop")

    def clear_fault(self) -> None:
        self._command("CLEAR_FAULT", "clear fault")

    # -- signing ---------------------------------------------------------------------------------------------------
    def install_key(self, new_key: bytes) -> None:
        """Put `new_key` on the fish: as is on a fish without a key, wrapped with the current key on a keyed
        one (this link must hold that key then); from the fish's ACK on, a keyed link signs with the new key (a
        link without one must connect again with it)."""
        new_key = fishlink.check_key(new_key)
        self._check_can_command("install key")
        signer = getattr(self.link, "signer", None)
        token = self._next_token()
        keyed = self.heartbeat is not None and self.heartbeat.fields["auth"] == fishlink.ENUMS["AUTH"]["KEYED"]
        if not keyed:  # provisioning: the key travels as is (do it over the cable)
            self.link.send("KEY_SET", token=token, action="INSTALL", key=new_key)
            self._await_ack(token, "install key")
            if signer is not None:
                self._switch_key(signer, new_key)
            return
        if signer is None:
            raise FishAuthError("install key: the fish is keyed: connect with its current key")
        ts = signer.next_timestamp()
        wrapped = fishlink.wrap_key(self.key, new_key, signer.link_id, ts)
        framer = self.link.stream.decoder.framer
        framer.next_key = new_key  # the frames after the ACK, signed with it, may come in the ACK's read
        try:
            self.link.send("KEY_SET", timestamp=ts, token=token, action="INSTALL", key=wrapped)  # signed at ts
            self._await_ack(token, "install key")
        finally:
            framer.next_key = None
        self._switch_key(signer, new_key)

    def remove_key(self) -> None:
        """Take the key off the fish (signed with it): it then takes unsigned frames, as one never keyed."""
        self._check_can_command("remove key")
        token = self._next_token()
        self._removing_key = token  # its ACK, signed, lets unsigned frames in from there on (_pump)
        try:
            self.link.send("KEY_SET", token=token, action="REMOVE")
            self._await_ack(token, "remove key")
        finally:
            self._removing_key = None
        self.allow_unsigned = True

    def _switch_key(self, signer: fishlink.Signer, key: bytes) -> None:
        signer.key = key
        self.key = key
        self.link.stream.decoder.framer.key = key

    # -- waiting -------------------------------------------------------------------------------------------------
    def wait(self, seconds: float) -> None:
        """Let `seconds` of the fish's time pass (sim time for sim://), handling messages meanwhile."""
        _seconds("seconds", seconds)
        end = self.link.now_s() + seconds
        while end - self.link.now_s() > _TIME_RESOLUTION_S:  # sim time moves in whole microseconds
            self._advance(min(_STEP_S, end - self.link.now_s()))
            self._drain()

    def wait_until(self, predicate: Callable[[Fish], bool], timeout_s: float) -> None:
        _seconds("timeout_s", timeout_s)
        end = self.link.now_s() + timeout_s
        while not predicate(self):
            if self.link.now_s() > end:
                raise FishTimeoutError(f"condition not met within {timeout_s} s")
            self._advance(0.05)
            self._drain()

    def telemetry(self, timeout_s: float | None = None) -> Iterator[fishlink.Message]:
        """Telemetry messages as they come (each wait bounded by timeout_s)."""
        limit = self.timeout_s if timeout_s is None else _seconds("timeout_s", timeout_s)
        while True:
            end = self.link.now_s() + limit
            got = None
            while got is None:
                for msg in self._pump(0.05):
                    if msg.name == "TELEMETRY":
                        got = msg
                if got is None and self.link.now_s() > end:
                    raise FishTimeoutError(f"no telemetry within {limit} s")
            yield got

    def on(self, message: str, callback: Callable[[fishlink.Message], None]) -> None:
        """Call callback(msg) for every message of that name."""
        self._callbacks.setdefault(message, []).append(callback)

    # -- simulation only -------------------------------------------------------------------------------------------
    def truth(self) -> dict:
        """The plant's ground truth (a simulated fish only)."""
        truth = getattr(self.link, "truth", None)
        if truth is None:
            raise FishError("ground truth exists only for a simulated fish (sim://)")
        return truth()

    @property
    def sim(self):
        """The simulation behind a simulated fish (hil_sim.sil.LockstepSil)."""
        sim = getattr(self.link, "sim", None)
        if sim is None:
            raise FishError("not a simulated fish")
        return sim

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> Fish:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _seconds(name: str, value: float) -> float:
    """A duration argument: a finite number of seconds, not negative (ValueError naming it)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name}: {value!r} is not a finite, non-negative number of seconds")
    return float(value)


def load_key(key: str | os.PathLike[str] | bytes) -> bytes:
    """A signing key: 32 bytes, or a file holding them (raw, or as 64 hex digits). ValueError naming the
    problem."""
    if isinstance(key, (bytes, bytearray)):
        return fishlink.check_key(bytes(key))
    path = Path(key)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"key file {str(path)!r}: {exc.strerror or exc}") from None
    if len(data) != fishlink.KEY_BYTES:
        try:
            data = bytes.fromhex(data.decode("ascii").strip())
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) != fishlink.KEY_BYTES:
        raise ValueError(f"key file {str(path)!r}: not a key ({fishlink.KEY_BYTES} bytes, or "
                         f"{2 * fishlink.KEY_BYTES} hex digits)")
    return data


def connect(url: str, timeout_s: float = 5.0, key: str | os.PathLike[str] | bytes | None = None, link_id: int = 1,
            allow_unsigned: bool = False, reconnect: bool | float = False, **options: Any) -> Fish:
    """Connect to a fish at `url` (see the module docstring); with `key` (bytes or a key file) every frame is
    signed under `link_id` and the fish's frames must be signed with it. Other options go to the transport
    (`baudrate=` for a serial port). ValueError for a bad URL or key, FishError if it cannot be opened or does
    not answer."""
    _seconds("timeout_s", timeout_s)
    signer = fishlink.Signer(load_key(key), link_id) if key is not None else None
    link = transports.open_link(url, **options, **({"signer": signer} if signer is not None else {}))
    try:
        return Fish(link, timeout_s, key=signer.key if signer is not None else None, allow_unsigned=allow_unsigned,
                    reconnect=reconnect)
    except BaseException:
        link.close()
        raise
