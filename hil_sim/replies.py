"""Replies waiting for their time on a half-duplex line, shared by the device emulators."""

from __future__ import annotations

import heapq
from collections import deque


class ReplyQueue:
    """Bytes that go out at a given time, in time order (and in order of scheduling at equal times)."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, bytes]] = []
        self._order = 0
        self.lateness_s: deque[float] = deque(maxlen=100_000)  # how late each reply left (now - its due time)

    def push(self, due: float, data: bytes) -> None:
        self._order += 1
        heapq.heappush(self._heap, (due, self._order, data))

    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now: float) -> bytes:
        """Everything due by `now`, concatenated."""
        out = bytearray()
        while self._heap and self._heap[0][0] <= now:
            due, _, data = heapq.heappop(self._heap)
            self.lateness_s.append(now - due)
            out += data
        return bytes(out)

    def due_times(self) -> list[float]:
        return sorted(t for t, _, _ in self._heap)

    def __len__(self) -> int:
        return len(self._heap)
