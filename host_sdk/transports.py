"""How the host reaches a fish: one link interface, many transports chosen by URL (pyserial's URL handlers and
python-can's backends are the model).

A link carries fishlink frames and keeps the fish's time:

    send(message, **fields)   encode one frame (from this link's side; signed with `signer` if it has one)
    send_bytes(data)          raw bytes to the other side (a frame built by hand)
    poll(timeout_s)           the frames from the other side that came (waiting at most timeout_s for some)
    now_s()                   the fish's time in seconds (sim time for a simulated fish in lockstep)
    advance(seconds)          let that much of the fish's time pass (sleep on a real link)
    close()

`signer` (a fishlink.Signer or None) and `stream` (the LinkStream its frames come through) are attributes; it
may offer `truth()` (the plant's ground truth) and `sim` (the simulation), for simulated fish.

`open_link(url)` picks the transport by the URL's scheme: a scheme registered with `register_transport()`, or
one a package declares under the entry-point group `crankfish.transports` (hil_sim declares `sim`), else
pyserial opens it (`/dev/ttyACM0`, `socket://host:port`, `rfc2217://`, `spy://`...). `loop://NAME` is an
in-process pair: the first and second link opened with the same NAME are connected back to back (a test plays
the fish on one end with `side="FISH"`).
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable
from importlib import metadata
from typing import Any, Protocol

from host_sdk.errors import LinkError
from protocol import fishlink

__all__ = ["Link", "LinkError", "LoopLink", "SerialLink", "open_link", "register_transport", "schemes"]
ENTRY_POINT_GROUP = "crankfish.transports"


class Link(Protocol):
    """What the Fish client needs of a transport (see the module docstring)."""

    signer: fishlink.Signer | None
    stream: fishlink.LinkStream

    def send(self, message: str, /, **fields: Any) -> None: ...

    def send_bytes(self, data: bytes) -> None: ...

    def poll(self, timeout_s: float) -> list[fishlink.Message]: ...

    def now_s(self) -> float: ...

    def advance(self, seconds: float) -> None: ...

    def close(self) -> None: ...


Opener = Callable[..., Link]
_REGISTRY: dict[str, Opener] = {}
_LOADED = [False]


def register_transport(scheme: str, opener: Opener) -> None:
    """Make `scheme://...` URLs open with opener(url, **options)."""
    _REGISTRY[scheme] = opener


def _entry_points() -> None:
    if _LOADED[0]:
        return
    _LOADED[0] = True
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        _REGISTRY.setdefault(ep.name, lambda url, _ep=ep, **options: _ep.load().open(url, **options))


def schemes() -> list[str]:
    """The schemes handled here (besides everything pyserial opens)."""
    _entry_points()
    return sorted(_REGISTRY)


def open_link(url: str, **options: Any) -> Link:
    """The link for a URL; ValueError for a bad URL, LinkError if it cannot be opened."""
    scheme = url.split("://", 1)[0] if "://" in url else ""
    if scheme and scheme not in _REGISTRY:
        _entry_points()
    if scheme in _REGISTRY:
        return _REGISTRY[scheme](url, **options)
    return SerialLink(url, **options)


class _Heartbeat:
    """The host's HEARTBEAT at 1 Hz from a thread (the fish's link-loss failsafe listens for it)."""

    def __init__(self, link: Any):
        self._link = link
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fishlink-heartbeat", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1.0):
            try:
                self._link.send("HEARTBEAT", spec_version_major=fishlink.VERSION[0],
                                spec_version_minor=fishlink.VERSION[1], spec_hash=fishlink.SPEC_HASH)
            except Exception:  # noqa: BLE001 - the port went away: the next read reports it; beats go on once
                continue  # it is open again (Fish.reconnect)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


def _why(exc: BaseException) -> str:
    """The reason an open failed, once: pyserial wraps the OSError ("could not open port X: [Errno 2] No such
    file or directory: 'X'", the port named twice and the errno too)."""
    text = getattr(exc, "strerror", None) or str(exc)
    if "[Errno" in text and "] " in text:
        text = text.split("] ", 1)[1].split(": '", 1)[0]
    return text


def check_socket_url(url: str) -> None:
    """A socket:// URL names a host and a port, and the host resolves: ValueError (no port) or LinkError (no
    such host) naming it, instead of what pyserial says (a TypeError's text for a missing port)."""
    import socket
    from urllib.parse import urlsplit

    if not url.startswith("socket://"):
        return
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{url}: the port is not a number (socket://HOST:PORT)") from None
    if not parts.hostname or port is None:
        raise ValueError(f"{url}: expected socket://HOST:PORT")
    try:
        socket.getaddrinfo(parts.hostname, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise LinkError(f"cannot open {url}: no host {parts.hostname!r} ({exc.strerror})") from None


class SerialLink:
    """A fishlink byte stream on anything pyserial opens; a thread sends the host HEARTBEAT at 1 Hz."""

    sender = "HOST"

    def __init__(self, url: str, baudrate: int = 921600, heartbeat: bool = True,
                 signer: fishlink.Signer | None = None):
        check_socket_url(url)
        self.url = url
        self.baudrate = baudrate
        self.port = self._open()
        self.stream = fishlink.LinkStream(sender="FISH", key=signer.key if signer is not None else None)
        self.signer = signer
        self.seq = 0
        self.lock = threading.Lock()
        self._held: list[fishlink.Message] = []  # read while advancing, handed out by the next poll
        self._beat = _Heartbeat(self) if heartbeat else None

    def _open(self) -> Any:
        import serial

        try:
            return serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0.02)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise LinkError(f"cannot open {self.url}: {_why(exc)}") from None

    def reopen(self) -> None:
        """Close the port and open it again (a board reset re-enumerates its USB serial, a bridge restarts):
        LinkError while it is not back. The frames half read are the old link's: the stream starts afresh."""
        with self.lock:
            with contextlib.suppress(OSError, ValueError):
                self.port.close()
            self.port = self._open()
            self.stream = fishlink.LinkStream(sender="FISH", key=self.stream.key)
            self._held = []

    def send(self, message: str, /, **fields: Any) -> None:
        with self.lock:
            frame = fishlink.encode(message, seq=self.seq, sender=self.sender, signer=self.signer, **fields)
            self.seq = (self.seq + 1) & 0xFF
            self._write(frame)

    def send_bytes(self, data: bytes) -> None:
        """Raw bytes to the fish (a frame built by hand)."""
        with self.lock:
            self._write(data)

    def _write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except Exception as exc:  # noqa: BLE001 - SerialException (an OSError), a closed port's, any: the link
            raise LinkError(f"the link failed: {exc}") from None

    def _read(self) -> list[fishlink.Message]:
        try:
            data = self.port.read(4096)
        except Exception as exc:  # noqa: BLE001 - SerialException (an OSError), a closed port's, any: the link
            raise LinkError(f"the link failed: {exc}") from None
        return self.stream.feed(data) if data else []

    def poll(self, timeout_s: float) -> list[fishlink.Message]:
        msgs, self._held = self._held + self._read(), []
        if not msgs and timeout_s > 0:
            time.sleep(min(timeout_s, 0.005))
        return msgs

    def now_s(self) -> float:
        return time.monotonic()

    def advance(self, seconds: float) -> None:
        """Let the time pass, reading meanwhile (the port's read timeout paces it)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._held += self._read()

    def close(self) -> None:
        if self._beat is not None:
            self._beat.stop()
        self.port.close()


class LoopLink:
    """One end of an in-process pair (`loop://NAME`): frames sent at one end arrive at the other. The host
    end sends host frames and takes the fish's; `side="FISH"` is the other end (a test playing the fish)."""

    _pending: dict[str, LoopLink] = {}
    _lock = threading.Lock()

    def __init__(self, url: str, side: str = "HOST", heartbeat: bool | None = None,
                 signer: fishlink.Signer | None = None):
        if side not in ("HOST", "FISH"):
            raise ValueError(f"loop://: side {side!r} is not HOST or FISH")
        self.name = url.split("://", 1)[1] or "default"
        self.sender = side
        self.inbox: queue.Queue[bytes] = queue.Queue()
        self.stream = fishlink.LinkStream(sender="FISH" if side == "HOST" else "HOST",
                                          key=signer.key if signer is not None else None)
        self.signer = signer
        self.peer: LoopLink | None = None
        self.seq = 0
        self.t0 = time.monotonic()
        with LoopLink._lock:
            other = LoopLink._pending.pop(self.name, None)
            if other is None:
                LoopLink._pending[self.name] = self
            else:
                self.peer, other.peer = other, self
        self._beat = _Heartbeat(self) if (side == "HOST" if heartbeat is None else heartbeat) else None

    @classmethod
    def open(cls, url: str, **options: Any) -> LoopLink:
        return cls(url, **options)

    def send(self, message: str, /, **fields: Any) -> None:
        frame = fishlink.encode(message, seq=self.seq, sender=self.sender, signer=self.signer, **fields)
        self.seq = (self.seq + 1) & 0xFF
        self.send_bytes(frame)

    def send_bytes(self, data: bytes) -> None:
        """Raw bytes to the other end (garbage, a frame built by hand); lost if no one is there yet."""
        if self.peer is not None:
            self.peer.inbox.put(bytes(data))

    def poll(self, timeout_s: float) -> list[fishlink.Message]:
        try:
            data = self.inbox.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return []
        while not self.inbox.empty():
            data += self.inbox.get_nowait()
        return self.stream.feed(data)

    def now_s(self) -> float:
        return time.monotonic() - self.t0

    def advance(self, seconds: float) -> None:
        time.sleep(seconds)

    def close(self) -> None:
        if self._beat is not None:
            self._beat.stop()
        with LoopLink._lock:
            if LoopLink._pending.get(self.name) is self:
                del LoopLink._pending[self.name]


register_transport("loop", LoopLink.open)
