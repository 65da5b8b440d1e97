"""A streaming frame decoder shared by the host's DYNAMIXEL and fishlink codecs (pymodbus-style framers).

A framer knows one wire format and does no I/O; `StreamDecoder` owns the buffer: bytes in, frames out,
with counters. After a bad CRC it rescans from the byte after the false start, so a valid frame that a
corrupt header swallowed is still found, and an incomplete candidate (a false header of a long frame) never
holds back a complete valid frame behind it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)


class CrcMismatchError(ValueError):
    """A frame's CRC does not match its bytes."""


class Framer(Protocol[T_co]):
    """One wire format: how a frame starts, how long it is, whether it is intact, what it means."""

    sync: bytes
    header_len: int
    max_frame_len: int

    def frame_length(self, buf: bytearray, i: int) -> int:
        """Total length of the frame whose header starts at buf[i] (header_len bytes present), -1 if impossible."""
        ...

    def check_and_decode(self, buf: bytearray, i: int, n: int) -> T_co:
        """The meaning of the frame buf[i:i + n] (read it during the call: the buffer changes after). Raise
        CrcMismatchError if its CRC is wrong (the decoder then rescans from the next byte), ValueError if it is
        CRC-valid but makes no sense (counted as malformed, skipped). The buffer and offsets, not a copy: the
        framer reads the fields in place (a copy of each frame was 5 % of a fishlink decode)."""
        ...


@dataclass
class DecoderCounters:
    """What a stream decoder saw: frames, bad CRCs, bytes that were not part of any frame, and
    CRC-valid frames the framer could not make sense of."""

    frames: int = 0
    crc_errors: int = 0
    garbage_bytes: int = 0
    malformed: int = 0


class StreamDecoder(Generic[T]):
    """Feed bytes, get decoded frames. `flush()` says the line went idle: a pending partial frame is
    then abandoned and the bytes after its start rescanned."""

    def __init__(self, framer: Framer[T], on_bad_crc: Callable[[bytes], None] | None = None):
        self.framer = framer
        self.counters = DecoderCounters()
        self.on_bad_crc = on_bad_crc  # told of each candidate frame whose CRC failed (a servo answers those)
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held that are not yet resolved."""
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[T]:
        self._buf += data
        return self._drain(idle=False)

    def flush(self) -> list[T]:
        return self._drain(idle=True)

    def _complete_after(self, buf: bytearray, i: int, end: int) -> int:
        """Start of the first complete frame with a good CRC after position i, or -1."""
        framer = self.framer
        j = buf.find(framer.sync, i + 1, end)
        while j >= 0 and end - j >= framer.header_len:
            n = framer.frame_length(buf, j)
            if 0 < n <= end - j:
                try:
                    framer.check_and_decode(buf, j, n)
                    return j
                except ValueError:  # CrcMismatchError included
                    pass
            j = buf.find(framer.sync, j + 1, end)
        return -1

    def _drain(self, idle: bool) -> list[T]:
        buf = self._buf
        framer = self.framer
        sync = framer.sync
        header_len = framer.header_len
        frame_length = framer.frame_length
        check_and_decode = framer.check_and_decode
        counters = self.counters
        out: list[T] = []
        pos = 0
        end = len(buf)
        frames = 0  # counted here, added once: a burst of frames is the hot path
        while pos < end:
            i = buf.find(sync, pos)
            if i < 0:
                # keep a partial sync at the end of the buffer, unless the line is idle
                keep = 0
                if not idle:
                    for k in range(min(len(sync) - 1, end - pos), 0, -1):
                        if buf.endswith(sync[:k]):
                            keep = k
                            break
                counters.garbage_bytes += end - pos - keep
                pos = end - keep
                break
            if i > pos:
                counters.garbage_bytes += i - pos
            pos = i
            if end - i < header_len:
                if idle:
                    counters.garbage_bytes += 1
                    pos = i + 1
                    continue
                break
            n = frame_length(buf, i)
            if n < 0:
                counters.garbage_bytes += 1
                pos = i + 1
                continue
            if end - i < n:
                if idle or n > framer.max_frame_len:
                    counters.garbage_bytes += 1
                    pos = i + 1
                    continue
                j = self._complete_after(buf, i, end)
                if j < 0:
                    break
                counters.garbage_bytes += j - i  # a false header of a long frame: the frame behind it wins
                pos = j
                continue
            try:
                decoded = check_and_decode(buf, i, n)
            except CrcMismatchError:
                counters.crc_errors += 1
                counters.garbage_bytes += 1
                if self.on_bad_crc is not None:
                    self.on_bad_crc(bytes(buf[i : i + n]))
                pos = i + 1
                continue
            except ValueError:
                counters.malformed += 1
                pos = i + n
                continue
            pos = i + n
            frames += 1
            out.append(decoded)
        counters.frames += frames
        del buf[:pos]
        return out
