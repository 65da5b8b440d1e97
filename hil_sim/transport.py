"""The `sim://` transport: a simulated fish (hil_sim.sil) behind the host SDK's link interface. hil_sim declares
it under the entry-point group `crankfish.transports` (pyproject.toml), so `host_sdk.connect("sim://...")` finds
it without the SDK knowing of the simulator.

URL: `sim://?runtime=micropython|cpython&fault=SIM_X=V&x=M&y=M&psi=RAD&seed=N&realtime=1&history_s=S&workdir=D
&key=PATH&plant=PATH&heap_kib=N` (heap_kib: the MicroPython heap, 512 by default; plant: a plant file,
parameters overriding hil_sim/plant/params.json;
key: a keyed fish, its signing key read from PATH; the host still signs only with the key it is
given itself)
(lockstep by default: time moves only when the host waits; the initial pose in metres and radians, CCW from
the x axis; realtime=1 runs the firmware on its own clock and the plant on wall time; the last history_s
seconds of ground truth are kept, 600 by default). Bad options raise ValueError naming them.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

from hil_sim.sil import LockstepSil
from protocol import fishlink

SIM_HISTORY_S = 600.0  # ground truth kept (and 200 frames a second of it) unless the URL says otherwise
OPTIONS = ("runtime", "fault", "x", "y", "psi", "realtime", "workdir", "seed", "history_s", "key", "plant",
           "heap_kib")
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off", "")


class SimLink:
    """A simulated fish: in lockstep, time moves only when the host waits (advance/poll); in real time it is
    wall time. `sim` is the LockstepSil, `truth()` the plant's ground truth."""

    sender = "HOST"

    def __init__(self, runtime: str = "micropython", faults: tuple[str, ...] = (),
                 pose: tuple[float, float, float] = (0.0, 0.0, 0.0), workdir: str | None = None,
                 realtime: bool = False, host_heartbeat: bool = True, firmware_params: dict | None = None,
                 clock_offset_us: int = 0, history_s: float | None = None, max_messages: int | None = None,
                 fish_key: bytes | None = None, signer: fishlink.Signer | None = None, plant: str | dict | None = None,
                 heap_kib: int | None = None, board: str | None = None):
        self._tmp = None if workdir else tempfile.TemporaryDirectory(prefix="crankfish-sim-")
        path = Path(workdir) if workdir else Path(self._tmp.name)
        realtime = realtime or board is not None  # a board config runs on the board's own clock
        self.realtime = realtime
        self.sim = LockstepSil(path, runtime=runtime, faults=faults, pose=pose, realtime=realtime,
                               host_heartbeat=host_heartbeat, firmware_params=firmware_params,
                               clock_offset_us=clock_offset_us, history_s=history_s, max_messages=max_messages,
                               fish_key=fish_key, host_signer=signer, plant=plant, heap_kib=heap_kib, board=board)
        self._seen = 0

    @property
    def sil(self) -> LockstepSil:
        return self.sim

    @classmethod
    def open(cls, url: str, **options: Any) -> SimLink:
        """A SimLink from a `sim://` URL (keyword options override it)."""
        kwargs = parse_url(url)
        kwargs.update(options)
        return cls(**kwargs)

    @property
    def signer(self) -> fishlink.Signer | None:
        return self.sim.host_signer

    @property
    def stream(self) -> fishlink.LinkStream:
        return self.sim.stream

    def send(self, message: str, /, **fields: Any) -> None:
        self.sim.send(self.sim.host_frame(message, **fields))

    def send_bytes(self, data: bytes) -> None:
        self.sim.send(bytes(data))

    def poll(self, timeout_s: float) -> list[fishlink.Message]:
        new, self._seen = self.sim.messages_since(self._seen)
        if not new and timeout_s > 0:  # nothing new: let up to 20 ms of fish time pass
            if self.realtime:
                time.sleep(min(timeout_s, 0.01))
            else:
                self.sim.run_until(self.sim.sim_us / 1e6 + min(timeout_s, 0.02))
            new, self._seen = self.sim.messages_since(self._seen)
        return new

    def now_s(self) -> float:
        return self.sim.sim_us / 1e6

    def advance(self, seconds: float) -> None:
        if self.realtime:
            time.sleep(seconds)
        else:
            self.sim.run_until(self.sim.sim_us / 1e6 + seconds)

    def truth(self) -> dict:
        return self.sim.plant.truth()

    def close(self) -> None:
        self.sim.close()
        if self._tmp is not None:
            self._tmp.cleanup()


def _boolean(key: str, text: str) -> bool:
    value = text.strip().lower()
    if value in _TRUE:
        return True
    if value in _FALSE:
        return False
    raise ValueError(f"sim://: {key} {text!r} is not a boolean (1/0, true/false, yes/no, on/off)")


def _number(key: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"sim://: {key} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"sim://: {key} {text!r} is not finite")
    return value


def parse_url(url: str) -> dict:
    """The SimLink keyword arguments a `sim://` URL stands for; ValueError naming a bad option."""
    query = parse_qs(urlparse(url).query, keep_blank_values=True)
    unknown = set(query) - set(OPTIONS)
    if unknown:
        raise ValueError(f"sim://: unknown option {sorted(unknown)[0]!r} (known: {', '.join(sorted(OPTIONS))})")
    for key, values in query.items():
        if key != "fault" and len(values) > 1:
            raise ValueError(f"sim://: {key} given {len(values)} times")
    runtime = query.get("runtime", ["micropython"])[0]
    if runtime not in ("micropython", "cpython"):
        raise ValueError(f"sim://: runtime {runtime!r} is not micropython or cpython")
    seed = query.get("seed", ["0"])[0]
    if not seed.isdigit():
        raise ValueError(f"sim://: seed {seed!r} is not a non-negative integer")
    pose = tuple(_number(key, query.get(key, ["0"])[0]) for key in ("x", "y", "psi"))
    history_s = _number("history_s", query.get("history_s", [str(SIM_HISTORY_S)])[0])
    if history_s <= 0:
        raise ValueError(f"sim://: history_s {history_s!r} must be a positive number of seconds")
    fish_key = None
    if "key" in query:
        path = query["key"][0]
        try:
            fish_key = fishlink.check_key(Path(path).read_bytes())
        except OSError as exc:
            raise ValueError(f"sim://: key {path!r}: {exc.strerror or exc}") from None
        except ValueError:
            raise ValueError(f"sim://: key {path!r} is not a {fishlink.KEY_BYTES}-byte key file") from None
    heap_kib = None
    if "heap_kib" in query:
        text = query["heap_kib"][0]
        if not text.isdigit() or not 16 <= int(text) <= 1 << 20:
            raise ValueError(f"sim://: heap_kib {text!r} is not a heap size in KiB (16 .. 1048576)")
        heap_kib = int(text)
    plant = None
    if "plant" in query:
        from hil_sim.sil import load_plant

        plant = load_plant(query["plant"][0])  # ValueError naming the file or the parameter
    faults = (f"SIM_DXL_SEED={seed}", f"SIM_IMU_SEED={seed}", f"SIM_LINK_SEED={seed}", *query.get("fault", []))
    return {"runtime": runtime, "faults": faults, "pose": pose, "workdir": query.get("workdir", [None])[0],
            "realtime": _boolean("realtime", query.get("realtime", ["0"])[0]), "history_s": history_s,
            "max_messages": int(history_s * 200), "fish_key": fish_key, "plant": plant, "heap_kib": heap_kib}
