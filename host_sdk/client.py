"""The host SDK: talk to a fish over any pyserial URL, or to a simulated one (`sim://`).

    import host_sdk
    with host_sdk.connect("sim://") as fish:          # firmware under MicroPython, plant, emulators
        fish.swim(freq_hz=1.0)
        fish.wait(10.0)                               # seconds of the fish's time
        fish.hold_heading(target_rad=-1.71, freq_hz=1.0)
        fish.wait_until(lambda f: abs(f.last_telemetry.heading_mrad + 1710) < 100, timeout_s=60)
        fish.params.set("HDG_KP", 2.5)

URLs: `/dev/ttyACM0`, `socket://host:port`, `rfc2217://host:port`, `loop://` (pyserial), and
`sim://?runtime=micropython|cpython&fault=SIM_X=V&x=M&y=M&psi=RAD&seed=N&realtime=1&history_s=S` (lockstep;
the initial pose in metres and radians, CCW from the x axis; realtime=1 paces the simulation on wall time;
the last history_s seconds of ground truth are kept, 600 by default, so a long run stays in bounded memory).
Every call that waits has a timeout and raises `FishTimeoutError`; a rejected command raises
`CommandRejectedError` with the firmware's reason; a firmware built from another protocol spec is refused at
connect (`SpecMismatchError`, naming both).
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

from protocol import fishlink

REASONS = {v: k for k, v in fishlink.ENUMS["REASON"].items()}
RESULTS = {v: k for k, v in fishlink.ENUMS["RESULT"].items()}


SIM_HISTORY_S = 600.0  # sim:// keeps this much ground truth (and 200 frames a second of it) unless told
_TIME_RESOLUTION_S = 1e-6  # what is left of a wait below this is no time at all (sim time is in whole us)


class FishError(Exception):
    """Base class of the SDK's errors."""


class FishTimeoutError(FishError, TimeoutError):
    pass


class SpecMismatchError(FishError):
    pass


class CommandRejectedError(FishError):
    def __init__(self, what: str, result: str, reason: str, detail: str):
        super().__init__(f"{what}: {result} ({reason}): {detail}")
        self.result, self.reason, self.detail = result, reason, detail


class SerialLink:
    """A fishlink byte stream on anything pyserial opens; a thread sends the host HEARTBEAT at 1 Hz."""

    def __init__(self, url: str, baudrate: int = 921600):
        import serial

        try:
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=0.02)
        except (serial.SerialException, ValueError) as exc:
            raise FishError(f"cannot open {url}: {exc}") from None
        self.stream = fishlink.LinkStream()
        self.seq = 0
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._beat = threading.Thread(target=self._heartbeat, daemon=True)
        self._beat.start()

    def send(self, message: str, /, **fields: Any) -> None:
        with self.lock:
            frame = fishlink.encode(message, seq=self.seq, **fields)
            self.seq = (self.seq + 1) & 0xFF
            self.port.write(frame)

    def _heartbeat(self) -> None:
        while not self._stop.wait(1.0):
            try:
                self.send("HEARTBEAT", spec_version_major=fishlink.VERSION[0], spec_version_minor=fishlink.VERSION[1],
                          spec_hash=fishlink.SPEC_HASH, sender="HOST")
            except Exception:  # noqa: BLE001 - the port went away; the next call reports it
                return

    def poll(self, timeout_s: float) -> list[fishlink.Message]:
        data = self.port.read(4096)
        if not data:
            time.sleep(min(timeout_s, 0.005))
            return []
        return self.stream.feed(data)

    def now_s(self) -> float:
        return time.monotonic()

    def advance(self, seconds: float) -> None:
        time.sleep(seconds)

    def close(self) -> None:
        self._stop.set()
        self._beat.join(timeout=2)
        self.port.close()


class SimLink:
    """A simulated fish in lockstep (hil_sim.sil): time moves only when the host waits."""

    def __init__(self, runtime: str = "micropython", faults: tuple[str, ...] = (),
                 pose: tuple[float, float, float] = (0.0, 0.0, 0.0), workdir: str | None = None,
                 realtime: bool = False, host_heartbeat: bool = True, firmware_params: dict | None = None,
                 clock_offset_us: int = 0, history_s: float | None = None, max_messages: int | None = None):
        from hil_sim.sil import LockstepSil

        self._tmp = None if workdir else tempfile.TemporaryDirectory(prefix="crankfish-sim-")
        path = Path(workdir) if workdir else Path(self._tmp.name)
        self.realtime = realtime
        self.sil = LockstepSil(path, runtime=runtime, faults=faults, pose=pose, realtime=realtime,
                               host_heartbeat=host_heartbeat, firmware_params=firmware_params,
                               clock_offset_us=clock_offset_us, history_s=history_s, max_messages=max_messages)
        self._seen = 0

    def send(self, message: str, /, **fields: Any) -> None:
        self.sil.send(self.sil.host_frame(message, **fields))

    def poll(self, timeout_s: float) -> list[fishlink.Message]:
        new, self._seen = self.sil.messages_since(self._seen)
        if not new and timeout_s > 0:  # nothing new: let up to 20 ms of fish time pass
            if self.realtime:
                time.sleep(min(timeout_s, 0.01))
            else:
                self.sil.run_until(self.sil.sim_us / 1e6 + min(timeout_s, 0.02))
            new, self._seen = self.sil.messages_since(self._seen)
        return new

    def now_s(self) -> float:
        return self.sil.sim_us / 1e6

    def advance(self, seconds: float) -> None:
        if self.realtime:
            time.sleep(seconds)
        else:
            self.sil.run_until(self.sil.sim_us / 1e6 + seconds)

    def close(self) -> None:
        self.sil.close()
        if self._tmp is not None:
            self._tmp.cleanup()


class Params:
    """The firmware's parameter table: get, set, list, save."""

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
        return self._value(reply)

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

    def __init__(self, link: SerialLink | SimLink, timeout_s: float = 5.0):
        self.link = link
        self.timeout_s = timeout_s
        self.params = Params(self)
        self.last_telemetry: fishlink.Message | None = None
        self.heartbeat: fishlink.Message | None = None
        self.heading_samples: list[fishlink.Message] = []
        self.status_texts: list[str] = []
        self._acks: dict[int, fishlink.Message] = {}
        self._replies: list[fishlink.Message] = []
        self._callbacks: dict[str, list[Callable[[fishlink.Message], None]]] = {}
        self._token = 0
        self._wait_heartbeat()

    # -- plumbing ----------------------------------------------------------------------------------------
    def _next_token(self) -> int:
        self._token = (self._token + 1) & 0xFFFF
        return self._token

    def _pump(self, timeout_s: float) -> list[fishlink.Message]:
        msgs = self.link.poll(timeout_s)
        for msg in msgs:
            if msg.name == "TELEMETRY":
                self.last_telemetry = msg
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
        return msgs

    def _wait_heartbeat(self) -> None:
        end = self.link.now_s() + self.timeout_s
        while self.heartbeat is None:
            self._pump(0.05)
            if self.link.now_s() > end:
                raise FishTimeoutError(f"no heartbeat from the fish within {self.timeout_s} s")
        hb = self.heartbeat
        if hb.spec_hash != fishlink.SPEC_HASH:
            host = f"{fishlink.VERSION[0]}.{fishlink.VERSION[1]} (0x{fishlink.SPEC_HASH:08X})"
            raise SpecMismatchError(
                f"the fish speaks fishlink {hb.spec_version_major}.{hb.spec_version_minor} (spec hash "
                f"0x{hb.spec_hash:08X}), this host {host}: update one of them")

    def _await_ack(self, token: int, what: str) -> fishlink.Message:
        end = self.link.now_s() + self.timeout_s
        while token not in self._acks:
            self._pump(0.05)
            if self.link.now_s() > end:
                raise FishTimeoutError(f"{what}: no acknowledgement within {self.timeout_s} s")
        ack = self._acks.pop(token)
        if ack.result != 0:
            raise CommandRejectedError(what, RESULTS.get(ack.result, str(ack.result)),
                                       REASONS.get(ack.reason, str(ack.reason)), ack.detail)
        return ack

    def _request(self, message: str, reply: str, what: str, /, **fields: Any) -> fishlink.Message:
        """Send a request and wait for its `reply` (same token); an ACK refusing it raises with the reason."""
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

    def _command(self, command: str, what: str, **fields: Any) -> None:
        token = self._next_token()
        self.link.send("COMMAND", token=token, command=command, **fields)
        self._await_ack(token, what)

    # -- commands -----------------------------------------------------------------------------------------------
    def swim(self, freq_hz: float) -> None:
        """Symmetric mode: straight swimming at freq_hz."""
        self._command("SWIM", f"swim {freq_hz} Hz", freq_mhz=_mhz(freq_hz))

    def turn(self, theta2_rad: float, freq_hz: float) -> None:
        """Asymmetric mode: motor 2 held at theta2_rad, motor 1 at freq_hz."""
        self._command("TURN", f"turn {theta2_rad} rad", freq_mhz=_mhz(freq_hz), theta2_mrad=_mrad(theta2_rad))

    def hold_heading(self, target_rad: float, freq_hz: float) -> None:
        """Heading control to target_rad (CCW, rad) at freq_hz."""
        self._command("HOLD_HEADING", f"hold heading {target_rad} rad", freq_mhz=_mhz(freq_hz),
                      target_mrad=_mrad(target_rad))

    def stop(self) -> None:
        self._command("STOP", "stop")

    def clear_fault(self) -> None:
        self._command("CLEAR_FAULT", "clear fault")

    # -- waiting -------------------------------------------------------------------------------------------------
    def wait(self, seconds: float) -> None:
        """Let `seconds` of the fish's time pass (sim time for sim://), handling messages meanwhile."""
        end = self.link.now_s() + seconds
        while end - self.link.now_s() > _TIME_RESOLUTION_S:  # sim time moves in whole microseconds
            if isinstance(self.link, SimLink):
                self.link.advance(min(0.1, end - self.link.now_s()))
            self._pump(min(0.05, max(0.0, end - self.link.now_s())))

    def wait_until(self, predicate: Callable[[Fish], bool], timeout_s: float) -> None:
        end = self.link.now_s() + timeout_s
        while not predicate(self):
            if self.link.now_s() > end:
                raise FishTimeoutError(f"condition not met within {timeout_s} s")
            if isinstance(self.link, SimLink):
                self.link.advance(0.05)
            self._pump(0.05)

    def telemetry(self, timeout_s: float | None = None) -> Iterator[fishlink.Message]:
        """Telemetry messages as they come (each wait bounded by timeout_s)."""
        limit = self.timeout_s if timeout_s is None else timeout_s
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
        """The plant's ground truth (sim:// only)."""
        if not isinstance(self.link, SimLink):
            raise FishError("ground truth exists only for sim://")
        return self.link.sil.plant.truth()

    @property
    def sim(self):
        if not isinstance(self.link, SimLink):
            raise FishError("not a simulated fish")
        return self.link.sil

    def close(self) -> None:
        self.link.close()

    def __enter__(self) -> Fish:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _mhz(freq_hz: float) -> int:
    if not 0 < freq_hz <= 10:
        raise ValueError(f"freq_hz: {freq_hz} is not in (0, 10]")
    return int(round(freq_hz * 1000))


def _mrad(angle_rad: float) -> int:
    value = int(round(angle_rad * 1000))
    if not -32768 <= value <= 32767:
        raise ValueError(f"angle: {angle_rad} rad is out of range")
    return value


def connect(url: str, timeout_s: float = 5.0, baudrate: int = 921600) -> Fish:
    """Connect to a fish. See the module docstring for the URLs."""
    if url.startswith("sim://"):
        query = parse_qs(urlparse(url).query)
        known = {"runtime", "fault", "x", "y", "psi", "realtime", "workdir", "seed", "history_s"}
        unknown = set(query) - known
        if unknown:
            raise ValueError(f"sim://: unknown option {sorted(unknown)[0]!r} (known: {', '.join(sorted(known))})")
        realtime = query.get("realtime", ["0"])[0] not in ("0", "")
        runtime = query.get("runtime", ["micropython"])[0]
        if runtime not in ("micropython", "cpython"):
            raise ValueError(f"sim://: runtime {runtime!r} is not micropython or cpython")
        seed = query.get("seed", ["0"])[0]
        if not seed.isdigit():
            raise ValueError(f"sim://: seed {seed!r} is not a non-negative integer")
        pose = []
        for key in ("x", "y", "psi"):
            text = query.get(key, ["0"])[0]
            try:
                value = float(text)
            except ValueError:
                raise ValueError(f"sim://: {key} {text!r} is not a number") from None
            if not math.isfinite(value):
                raise ValueError(f"sim://: {key} {text!r} is not finite")
            pose.append(value)
        history = query.get("history_s", [str(SIM_HISTORY_S)])[0]
        try:
            history_s = float(history)
        except ValueError:
            raise ValueError(f"sim://: history_s {history!r} is not a number") from None
        if not math.isfinite(history_s) or history_s <= 0:
            raise ValueError(f"sim://: history_s {history!r} must be a positive number of seconds")
        faults = (f"SIM_DXL_SEED={seed}", f"SIM_IMU_SEED={seed}", f"SIM_LINK_SEED={seed}", *query.get("fault", []))
        link = SimLink(runtime=runtime, faults=faults, pose=(pose[0], pose[1], pose[2]),
                       workdir=query.get("workdir", [None])[0], realtime=realtime, history_s=history_s,
                       max_messages=int(history_s * 200))
        try:
            return Fish(link, timeout_s)
        except BaseException:
            link.close()
            raise
    link = SerialLink(url, baudrate)
    try:
        return Fish(link, timeout_s)
    except BaseException:
        link.close()
        raise
