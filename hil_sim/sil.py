"""Lockstep software-in-the-loop: the firmware (MicroPython unix port, or CPython) in its own process, the
plant and the device emulators here, time owned by the plant (docs/design.md §1; ArduPilot's lockstep SITL).

The firmware's clock HAL sends b'T' + u64 target_us on the clock FIFO and blocks. This side then reads the
device requests the firmware wrote before (they are already in the pty buffers), advances the physics in
1 ms steps to the target, writes every device reply that falls due on the way, delivers host-link frames
scheduled for that sim time, and answers b't' + u64 now_us. Results do not depend on the machine's speed.

With realtime=True the firmware runs on its ordinary system clock (HAL "unix", no clock channel) and this side
steps the plant on wall time, answering requests as their replies fall due (what `sim serve` and
sim://?realtime=1 use; not deterministic, by nature).

Faults of the fish's own side (SIM_* parameters, settable while it runs): SIM_FW_STALL_MS (the firmware gets
no time for that long, once: in lockstep its next sleep comes back that much later while plant and servos run
on; in real time its process is stopped with SIGSTOP), SIM_LINK_GARBAGE_BPS (random bytes into the fish's
host link, in sim time) and SIM_LINK_ECHO (the fish's own frames echoed back into its input). Bytes the link
cannot take at once are dropped and counted, as a UART overruns; the simulator never waits on the firmware.
`clock_offset_us` starts the firmware's 30-bit tick counter that far along its circle; `history_s` and
`max_messages` bound what is kept in memory (a long `sim serve`).

    with LockstepSil(tmp_path) as sil:
        sil.run_until(2.0)                       # sim seconds
        sil.send(fishlink.encode("COMMAND", token=1, command="SWIM", freq_mhz=1000))
        sil.run_until(12.0)
        sil.messages("TELEMETRY"), sil.plant.truth()
"""

from __future__ import annotations

import gc
import json
import math
import os
import random
import select
import shutil
import signal
import struct
import subprocess
import threading
import time
from collections import deque
from pathlib import Path

from hil_sim import firmware
from hil_sim.bno055 import EmulatedBno055
from hil_sim.cache import cache_folder
from hil_sim.params import SimParams
from hil_sim.plant.swimmer import FishPlant, SwimmerTables
from hil_sim.pty import COUNT_MASK, FifoPair, PtyLink
from hil_sim.server import CpuClaim, parent_death_signal, realtime_thread
from hil_sim.servo_bus import ServoBus
from protocol import fishlink

ROOT = Path(__file__).resolve().parent.parent
SHIM_DIR = Path(__file__).resolve().parent / "mp_shim"  # `machine` for the unix port (BoardRun)
CLOCK_REQUEST_LEN = 21  # 'T'|'W', u64 target (us), u32 bytes written to dxl, imu, link (firmware_py.hal.unix)
HOST_TX_BUFFER = 65536  # host bytes that may wait for the fish to read its link (then the oldest are lost)
_TABLES: dict[int, SwimmerTables] = {}


def load_plant(source: str | os.PathLike[str] | dict | None) -> dict:
    """Plant parameters to override (a plant file: JSON {name: value} or {name: {"value": v}}, as
    hil_sim/plant/params.json has them); ValueError naming an unknown name or a bad value."""
    if source is None:
        return {}
    if isinstance(source, dict):
        raw = source
    else:
        try:
            raw = json.loads(Path(source).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"plant file {str(source)!r}: {exc}") from None
    if not isinstance(raw, dict):
        raise ValueError("a plant file is a JSON object of parameter names and values")
    from hil_sim.plant.swimmer import SwimmerParams
    from hil_sim.plant.tail import param_values

    known = {**SwimmerParams().values, **{k: v for k, v in param_values("mechanism").items()
                                          if isinstance(v, (int, float)) and k != "sigma"}}
    out = {}
    for name, value in raw.items():
        value = value.get("value") if isinstance(value, dict) else value
        if name not in known:
            raise ValueError(f"plant: unknown parameter {name!r} (hil_sim/plant/params.json lists them)")
        if isinstance(value, bool) or not isinstance(value, (int, float, list)) or (
                isinstance(value, float) and not math.isfinite(value)):
            raise ValueError(f"plant: {name} = {value!r} is not a number")
        out[name] = value
    return out


def load_compiled() -> float:
    """Load what every lockstep or real-time simulation in this process shares, once: numba's compiled plant (the
    servos, the swimmer and the battery in one kernel: numba's first compiled call in a process sets up its typing,
    ~0.1 s) and the default swimmer tables. Returns the seconds it took (0 once loaded). A scenario's clock starts
    after it, as after the imports (scenario.run)."""
    if _TABLES:
        return 0.0
    start = time.monotonic()
    FishPlant(ServoBus([1, 2], SimParams()).servos, tables=_shared_tables()).warm_up()
    return time.monotonic() - start


def _shared_tables() -> SwimmerTables:
    """Swimmer tables are the same for every run with default parameters: made once per process, their rows from
    the cache folder (XDG_CACHE_HOME/crankfish/tables) where an earlier process saved them."""
    if 0 not in _TABLES:
        from hil_sim.plant.swimmer import SwimmerParams

        _TABLES[0] = SwimmerTables.cached(SwimmerParams(), cache_folder("tables"))
    return _TABLES[0]


BUILD_LINK = "fw"  # in a run's folder: the firmware's .mpy build, imported by this short relative path
FIRMWARE_STDERR = "firmware_stderr.txt"  # in a run's folder: what a firmware that died wrote (its traceback)


def firmware_command(runtime: str, firmware_root: Path | None = None, heap_kib: int | None = None,
                     args: tuple[str, ...] = ("-m", "firmware_py"),
                     workdir: Path | None = None) -> tuple[list[str], dict[str, str]]:
    """How to start the firmware; firmware_root is the folder holding firmware_py (default: this package's);
    heap_kib: the unix port's heap (default firmware.HEAP, 512K); args: what to run (a board runs main.py).
    With `workdir` (the process's working folder) MicroPython imports the build through a link there,
    BUILD_LINK: every module's __file__ is an interned name on its heap, and the build cache's absolute path
    (~70 characters a module, more under a long home) took 1.5 KiB and made the heap a run needs depend on
    where the cache is. A board's paths are as short (firmware_py/app.mpy)."""
    heap = f"{int(heap_kib)}K" if heap_kib else firmware.HEAP
    cmd, env = firmware.command(runtime, list(args), firmware_root or ROOT, heapsize=heap)
    if runtime == "micropython" and workdir is not None:
        link = Path(workdir) / BUILD_LINK
        try:
            if link.is_symlink() or link.exists():
                link.unlink()
            link.symlink_to(env["MICROPYPATH"], target_is_directory=True)
        except OSError:  # no symlinks here: the absolute path still works
            return cmd, env
        env["MICROPYPATH"] = BUILD_LINK
    return cmd, env


def _firmware_preexec(realtime: bool, cpu: CpuClaim | None = None):
    """The firmware process's preexec_fn. Linux: it gets SIGKILL when the thread that started it ends (a simulator
    killed before the firmware opened its clock FIFOs otherwise leaves it blocked in open() for good). In real
    time, best effort: nice -10 and the real-time round-robin policy, the board's CPU being the firmware's own
    (beside a busy process its loop missed ten periods: the watchdog tripped in a terminal test). In lockstep: on
    the CPU of the simulator's thread (`cpu`, CpuClaim)."""
    die_with_parent = parent_death_signal()
    if die_with_parent is None:
        return None

    def preexec() -> None:
        die_with_parent()
        if cpu is not None:
            cpu.pin()
        if realtime:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, -10)  # absolute: a parent at nice -10 already gives no -20
            except OSError:
                pass
            realtime_thread()  # a MicroPython firmware is one thread: the process's policy

    return preexec


class _ExternalFirmware:
    """Stands in for the firmware's process when the user runs the firmware themselves (on the unix port, against
    the devices' ptys in the work folder): it never exits on its own."""

    pid = None
    stdout = stderr = None
    returncode = None

    def poll(self) -> None:
        return None

    def terminate(self) -> None:
        pass

    kill = terminate

    def wait(self, timeout: float | None = None) -> int:
        return 0


class FirmwareDiedError(RuntimeError):
    """The firmware process ended (or the lockstep server failed); `output`: the file with what the firmware
    wrote to stderr (its traceback), in the run's folder, or None."""

    def __init__(self, message: str, output: Path | None = None):
        super().__init__(message)
        self.output = output


class BoardRun:
    """The firmware as a board runs it: firmware_py compiled to .mpy (as `crankfish flash --mpy`), main.py =
    firmware_py/board_main.py, board.json = a board config (its UART ids, direction pin, USB serial) with the
    files in the work folder, `machine` from hil_sim/mp_shim (UARTs over the SIL's ptys, the half-duplex line
    modelled) and the board HAL's own clock (time.ticks_us: real time)."""

    @staticmethod
    def read_config(config_path: Path) -> dict:
        """The board config, or ValueError naming what is wrong with it (as the firmware's check would)."""
        from firmware_py.boot import check_config

        try:
            board = json.loads(Path(config_path).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"board config {str(config_path)!r}: {exc}") from None
        problem = check_config(board)
        if problem is None and board.get("hal") != "board":
            problem = 'not a board config ("hal": "board")'
        if problem is not None:
            raise ValueError(f"board config {str(config_path)!r}: {problem}")
        return board

    def __init__(self, sil: LockstepSil, config_path: Path, firmware_root: Path | None, heap_kib: int | None,
                 dir_pin_wired: str | int | None = None):
        """dir_pin_wired: the pin the bus buffer's direction input is really wired to (default: the config's
        dir_pin; another one is a wiring mistake the shim then reproduces: the master never gets the line)."""
        board = self.read_config(config_path)
        ports = board.get("ports", {})
        uarts: dict[str, str] = {}
        self.usb_cdc = None
        for name in ("dxl", "imu", "link"):
            cfg = ports.get(name) if isinstance(ports, dict) else None
            if not isinstance(cfg, dict):
                raise ValueError(f"board config {str(config_path)!r}: ports: no {name!r} port")
            if cfg.get("usb_cdc"):
                if name != "link":
                    raise ValueError(f"board config {str(config_path)!r}: ports.{name}: only the link can be USB")
                self.usb_cdc = sil.links[name].slave_path
            elif "uart" not in cfg:
                raise ValueError(f"board config {str(config_path)!r}: ports.{name}: no \"uart\" (or \"usb_cdc\")")
            else:
                uarts[str(cfg["uart"])] = sil.links[name].slave_path
        workdir = sil.workdir
        self.workdir = workdir
        self.shim_log = workdir / "machine_log.json"
        config = {**board, "servo_ids": sil.config["servo_ids"], "params_file": "params.json",
                  "key_file": "crankfish.key", "link_state_file": "crankfish_link.json",
                  "crash_file": "crankfish_crash.json"}
        (workdir / "board.json").write_text(json.dumps(config, indent=1))
        sil.config = config
        shutil.copy2(Path(firmware_root or ROOT) / "firmware_py" / "board_main.py", workdir / "main.py")
        wired = ports["dxl"].get("dir_pin") if dir_pin_wired is None else dir_pin_wired
        half = {"uart": ports["dxl"].get("uart"), "dir_pin": wired} if wired is not None else {}
        (workdir / "machine.json").write_text(json.dumps({"uarts": uarts, "half_duplex": half,
                                                           "log": str(self.shim_log)}))
        cmd, env = firmware_command("micropython", firmware_root, heap_kib, ("main.py",), workdir)
        env["MICROPYPATH"] = env["MICROPYPATH"] + os.pathsep + str(SHIM_DIR)
        env["CRANKFISH_MACHINE"] = str(workdir / "machine.json")
        self.cmd, self.env = cmd, env
        self._cdc = None

    def start(self) -> subprocess.Popen:
        stdout = subprocess.PIPE
        stdin = None
        if self.usb_cdc is not None:  # the host link is the board's USB serial: the process's stdin and stdout
            import tty

            self._cdc = os.open(self.usb_cdc, os.O_RDWR | os.O_NOCTTY)
            tty.setraw(self._cdc)
            stdin = stdout = self._cdc
        # not at the real-time policy: the shim's half-duplex model judges the line's turn-around in the board's
        # own time, and at SCHED_RR beside two busy processes 3 boots in 4 lost statuses (at normal priority 0 in 4)
        return subprocess.Popen(self.cmd, env=self.env, cwd=str(self.workdir), stdin=stdin, stdout=stdout,
                                stderr=subprocess.PIPE, preexec_fn=_firmware_preexec(realtime=False))

    def line_losses(self) -> dict[str, dict[str, int]]:
        """What the half-duplex model dropped, per UART id (the shim writes it as losses happen, at most every
        200 ms; {} while there were none)."""
        try:
            logged = json.loads(self.shim_log.read_text())
        except (OSError, ValueError):
            return {}
        logged.pop("wdt", None)
        return logged

    def watchdog(self) -> dict | None:
        """The board's machine.WDT as the shim saw it: timeout_ms, feeds, late_feeds (a board would have reset
        there), longest_gap_ms; None if the firmware made none."""
        try:
            return json.loads(self.shim_log.read_text()).get("wdt")
        except (OSError, ValueError, AttributeError):
            return None

    def close(self) -> None:
        if self._cdc is not None:
            os.close(self._cdc)
            self._cdc = None


# the firmware's reply timeouts in real time, unless firmware_params say others: 4x and 3.3x a board's, and the
# longest cycle they allow (two servo tries and an IMU read, 40 ms) still well inside the loop watchdog's 100 ms
# (at their maximum, 50 ms each, a late cycle tripped it)
REALTIME_REPLY_TIMEOUTS = {"IMU_TIMEOUT_US": 20000, "DXL_TIMEOUT_US": 10000}


class LockstepSil:
    def __init__(self, workdir: str | os.PathLike[str], runtime: str = "micropython", faults: tuple[str, ...] = (),
                 params: SimParams | None = None, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 firmware_params: dict | None = None, host_heartbeat: bool = True, record_goals: bool = False,
                 realtime: bool = False, bridge: str | os.PathLike[str] | None = None,
                 firmware_root: str | os.PathLike[str] | None = None, clock_offset_us: int = 0,
                 history_s: float | None = None, max_messages: int | None = None,
                 servo_ids: tuple[int, ...] = (1, 2), extra_config: dict | None = None,
                 fish_key: bytes | None = None, host_signer: fishlink.Signer | None = None,
                 external_firmware: bool = False, plant: str | os.PathLike[str] | dict | None = None,
                 heap_kib: int | None = None, board: str | os.PathLike[str] | None = None,
                 board_dir_pin_wired: str | int | None = None):
        if external_firmware and not realtime:
            raise ValueError("an external firmware runs on its own clock: external_firmware needs realtime=True")
        if board is not None and (not realtime or runtime != "micropython" or external_firmware):
            raise ValueError("board: a board config runs on the board's clock, under micropython: realtime=True")
        self.workdir = Path(workdir).resolve()  # the firmware runs with this as its working directory
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.params = params or SimParams()
        self.params.update(faults)
        overrides = load_plant(plant)  # a bad plant file fails here, before anything is started
        self.realtime = realtime
        self.links = {name: PtyLink(self.workdir / f"tty{name}") for name in ("dxl", "imu", "link")}
        self.clock_link = None if realtime else FifoPair(self.workdir, "clock")
        # in the order of the byte counts in a clock request (firmware_py.hal.unix.LockstepClock.PORT_SLOTS)
        self._counted_links = (self.links["dxl"], self.links["imu"], self.links["link"])
        if not realtime:
            for link in self.links.values():
                link.settling = True  # every reply readable by the firmware before its clock answer goes
        self.lockstep_late = 0  # lockstep rounds where bytes were not through a pty within a second (run not exact)
        params_file = self.workdir / "params.json"
        if realtime and not external_firmware and (firmware_params or not params_file.exists()):
            # the emulated devices answer from a Python thread on a shared host: beside a CPU-bound process their
            # acknowledgements at boot came later than a board's timeouts (IMU 5 ms, servos 3 ms) three times in a
            # row, and the fish booted into FAILSAFE ("boot: IMU: write 7 failed"). Unless asked otherwise, the
            # firmware waits for them longer (lockstep answers every request on time). A params file the firmware
            # stored in this folder before is left as it is.
            firmware_params = {**REALTIME_REPLY_TIMEOUTS, **(firmware_params or {})}
        if firmware_params:
            params_file.write_text(json.dumps(firmware_params))
        self.config = {
            "hal": "unix" if realtime else "lockstep",  # real time: the firmware on its ordinary system clock
            "ports": {name: {"path": self.links[name].path if external_firmware else self.links[name].slave_path}
                      for name in ("dxl", "imu", "link")},
            "servo_ids": list(servo_ids),
            "params_file": str(params_file),
        }
        if self.clock_link is not None:
            self.config["clock_fifos"] = self.clock_link.paths
        self.config["key_file"] = str(self.workdir / "crankfish.key")
        self.config["link_state_file"] = str(self.workdir / "crankfish_link.json")
        self.config["crash_file"] = str(self.workdir / "crankfish_crash.json")
        if fish_key is not None:  # a keyed fish: its key file, as `crankfish flash --key` leaves it on a board
            Path(self.config["key_file"]).write_bytes(fishlink.check_key(fish_key))
        self.host_signer = host_signer  # the harness's host side signs with it, and checks the fish's frames
        if clock_offset_us:
            self.config["clock_offset_us"] = int(clock_offset_us) % (1 << 30)
        self.config.update(extra_config or {})
        self.config_path = self.workdir / "board.json"
        self.config_path.write_text(json.dumps(self.config, indent=1))
        self.runtime = runtime
        # lockstep: the firmware and the simulation thread take turns on one CPU (CpuClaim says why)
        self._cpu = CpuClaim() if not realtime and not external_firmware else None
        if self._cpu is not None:
            # started before the plant is made: its start (MicroPython, the firmware's imports, ~30 ms) runs beside
            # the plant's (numba's first compiled call, ~70 ms, where load_compiled() has not run already), and it
            # then waits at its first clock request
            self._start_firmware(firmware_root, heap_kib)
        try:
            self.bus = ServoBus(servo_ids, self.params)
            for servo in self.bus.servos:
                servo.table.set("BAUD_RATE", 3)  # the lab's servos are set to 1 Mbit/s
            self.imu = EmulatedBno055(self.params)
            if overrides:  # a fitted or perturbed plant: its own tables (and mechanism)
                from hil_sim.plant.kinematics import Mechanism
                from hil_sim.plant.swimmer import SwimmerParams
                from hil_sim.plant.tail import param_values

                geometry = param_values("mechanism")
                mech = Mechanism(**{**geometry, **{k: v for k, v in overrides.items() if k in geometry}})
                swimmer = SwimmerParams({k: v for k, v in overrides.items() if k not in geometry})
                self.plant = FishPlant(self.bus.servos, mech=mech, params=swimmer, tables=SwimmerTables(swimmer),
                                       history_s=history_s)
            else:
                self.plant = FishPlant(self.bus.servos, tables=_shared_tables(), history_s=history_s)
            self.plant_overrides = overrides
            self.plant.set_pose(*pose)
            self.plant.imu = self.imu
            self.imu.set_truth(pose[2], 0.0)
            self.bus.physics = self.plant
            self.plant.warm_up()
        except BaseException:  # nothing of this run is left behind: its firmware, CPU, ptys and FIFOs
            if self._cpu is not None:
                self.proc.kill()
                self.proc.wait(5)
                for stream in (self.proc.stdout, self.proc.stderr):
                    stream.close()
            self._release_channels()
            raise
        self.sim_us = 0
        self._limit_us = 0
        # lockstep: the simulation thread waits at the limit (the firmware held at its next clock request, all it
        # sent before taken in): only then may the test's side read the time, the frames, and send
        self._parked = False
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._outbox: list[tuple[int, bytes]] = []
        self.stream = fishlink.LinkStream(key=host_signer.key if host_signer is not None else None)
        self.received: deque[tuple[float, fishlink.Message]] = deque(maxlen=max_messages)
        self.received_count = 0  # every frame ever received (the deque may hold only the newest)
        self.link_bytes_from_fish = 0
        self.link_rng = random.Random(int(self.params["SIM_LINK_SEED"]))
        self._garbage_due = 0.0  # garbage bytes owed to the link (fractions carried over)
        self._garbage_t_us = 0
        # dropped: garbage or echoes the fish's full input did not take; host_dropped: host bytes lost when the
        # adapter's buffer (HOST_TX_BUFFER bytes waiting for the fish to read) overflowed
        self.link_counters = {"garbage": 0, "echoed": 0, "dropped": 0, "host_dropped": 0, "stalls": 0,
                              "bridge_lost": 0}
        self._host_tx = bytearray()  # host bytes the fish's input has not taken yet (a USB adapter's buffer)
        self.host_heartbeat = host_heartbeat  # the harness plays a host that sends HEARTBEAT at 1 Hz
        self._next_heartbeat_us = 0
        self._host_seq = 0
        self._seq_lock = threading.Lock()
        self.record_goals = record_goals
        # (t, motor-2 operating mode or 0 while its torque is off, goal position, present position, goal velocity)
        self.goals: list[tuple[float, int, int, int, int]] = []
        self.error: BaseException | None = None
        # an external host (a pty published at `bridge`) instead of this harness's own host side
        self.bridge = PtyLink(bridge) if bridge is not None else None
        self.board = None
        if board is not None:
            self.board = BoardRun(self, Path(board), Path(firmware_root) if firmware_root else None, heap_kib,
                                  board_dir_pin_wired)
        if realtime:
            gc.freeze()  # what exists now is never collected again: no long gen-2 pause while serving replies
        if external_firmware:  # the user starts it: micropython -m firmware_py --config WORKDIR/board.json
            self.proc = _ExternalFirmware()
        elif self.board is not None:
            self.proc = self.board.start()
        elif realtime:
            self._start_firmware(firmware_root, heap_kib)
        self._stall_timer: threading.Timer | None = None
        if realtime:
            self.params.observe(self._stall_in_real_time)
        self._thread = threading.Thread(target=self._serve_realtime if realtime else self._serve,
                                        name="realtime" if realtime else "lockstep", daemon=True)
        self._thread.start()

    def _start_firmware(self, firmware_root: str | os.PathLike[str] | None, heap_kib: int | None) -> None:
        """The firmware's process, on this SIL's config (`self.proc`)."""
        cmd, env = firmware_command(self.runtime, Path(firmware_root) if firmware_root else None, heap_kib,
                                    workdir=self.workdir)
        self.proc = subprocess.Popen([*cmd, "--config", str(self.config_path)], env=env, cwd=str(self.workdir),
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     preexec_fn=_firmware_preexec(self.realtime, self._cpu))

    # -- control from the test ------------------------------------------------------------------------------
    def run_until(self, t_s: float, timeout_s: float = 120.0) -> None:
        """Let the firmware run until sim time t_s (then it is held at its next clock request)."""
        target = int(round(t_s * 1e6))
        end = time.monotonic() + timeout_s
        with self._cond:
            self._limit_us = max(self._limit_us, target)
            self._cond.notify_all()
            # lockstep: until the simulation waits at the limit, not merely has its clock there (it may be in the
            # middle of that step, or the firmware's next frames not yet read: a race, not the same run twice)
            while self.sim_us < target or not (self.realtime or self._parked):
                if self.error is not None:
                    raise FirmwareDiedError(f"lockstep server failed: {self.error!r}")
                if self.proc.poll() is not None:
                    text = self._stderr()
                    output = self.workdir / FIRMWARE_STDERR
                    try:
                        output.write_text(text)
                    except OSError:
                        output = None
                    raise FirmwareDiedError(f"firmware exited ({self.proc.returncode}): {text[-2000:]}", output)
                left = end - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"sim time {self.sim_us / 1e6:.3f} s did not reach {t_s} s in {timeout_s} s")
                self._cond.wait(min(left, 0.2))

    def host_frame(self, message_name: str, /, **fields) -> bytes:
        """A frame from the harness's host side, with its own sequence numbers."""
        with self._seq_lock:
            frame = fishlink.encode(message_name, seq=self._host_seq, signer=self.host_signer, **fields)
            self._host_seq = (self._host_seq + 1) & 0xFF
        return frame

    def command(self, command: str, at_s: float | None = None, **fields) -> None:
        self.send(self.host_frame("COMMAND", command=command, **fields), at_s)

    def send(self, frame: bytes, at_s: float | None = None) -> None:
        """Deliver a host frame to the firmware at sim time at_s (default: now)."""
        at = self.sim_us if at_s is None else int(round(at_s * 1e6))
        with self._cond:
            self._outbox.append((at, frame))
            self._outbox.sort(key=lambda item: item[0])

    def messages(self, name: str | None = None) -> list[fishlink.Message]:
        with self._cond:
            return [m for _, m in self.received if name is None or m.name == name]

    def messages_since(self, count: int) -> tuple[list[fishlink.Message], int]:
        """The frames received after the first `count` ever received (those still held), and the new count."""
        with self._cond:
            new = self.received_count - count
            held = len(self.received)
            items = list(self.received)[held - min(new, held):] if new > 0 else []
            return [m for _, m in items], self.received_count

    def timed(self, name: str | None = None) -> list[tuple[float, fishlink.Message]]:
        """(sim time of arrival, message) for every frame from the fish of that name (None: all)."""
        with self._cond:
            return [(t, m) for t, m in self.received if name is None or m.name == name]

    def close(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._stall_timer is not None:
            self._stall_timer.cancel()
            self._continue()
        with self._cond:
            self._cond.notify_all()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout_s)
        self._thread.join(timeout=timeout_s)
        self._release_channels()
        if self.bridge is not None:
            self.bridge.close()
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
        if self.board is not None:
            self.board.close()
        link = self.workdir / BUILD_LINK
        if link.is_symlink():  # the build stays in the cache; a kept run's folder holds no link into it
            link.unlink()

    def _release_channels(self) -> None:
        """Give back the claimed CPU, close the ptys and the clock FIFOs."""
        if self._cpu is not None:
            self._cpu.close()
        for link in self.links.values():
            link.close()
        if self.clock_link is not None:
            self.clock_link.close()

    def __enter__(self) -> LockstepSil:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _stderr(self) -> str:
        """What the ended firmware wrote to stderr (its last 64 KiB)."""
        try:
            return (self.proc.stderr.read() or b"").decode(errors="replace")[-65536:] if self.proc.stderr else ""
        except ValueError:
            return ""

    # -- the lockstep server ----------------------------------------------------------------------------------
    def _serve(self) -> None:
        if self._cpu is not None:
            self._cpu.pin()  # this thread only
        clock = self.clock_link
        pending = bytearray()
        try:
            while not self._stop.is_set():
                if not clock.wait_readable(0.05):
                    if self.proc.poll() is not None:
                        with self._cond:
                            self._cond.notify_all()
                        return
                    continue
                pending += clock.read()
                while len(pending) >= CLOCK_REQUEST_LEN:
                    if pending[0] not in (0x54, 0x57):  # 'T' advance to, 'W' advance until a reply
                        del pending[0]
                        continue
                    until_io = pending[0] == 0x57
                    # the target, then the bytes the firmware has written to dxl, imu, link (firmware_py.hal.unix)
                    target, *written = struct.unpack_from("<QIII", pending, 1)
                    del pending[:CLOCK_REQUEST_LEN]
                    stall_ms = self.params["SIM_FW_STALL_MS"]
                    if stall_ms and not until_io:  # the board hangs between two cycles; all else runs on
                        self.params.set("SIM_FW_STALL_MS", 0)
                        self.link_counters["stalls"] += 1
                        target = max(target, self.sim_us + int(stall_ms * 1000))
                    self._advance(target, until_io, written)
                    for link in self.links.values():
                        if not link.settle():
                            self.lockstep_late += 1
                    clock.write(b"t" + struct.pack("<Q", self.sim_us))
        except BaseException as exc:  # noqa: BLE001 - reported to run_until
            self.error = exc
            with self._cond:
                self._cond.notify_all()

    def _serve_realtime(self) -> None:
        """Real time (docs/design.md §1): the plant steps on wall time, the firmware runs on its own system clock;
        requests are answered when their reply falls due, input is taken as it comes."""
        realtime_thread()  # the devices' side of the bus answers on time beside busy processes (where allowed)
        bus, imu = self.bus, self.imu
        fds = [link.master for link in self.links.values()] + ([self.bridge.master] if self.bridge else [])
        start = time.monotonic()
        try:
            while not self._stop.is_set():
                if self.proc.poll() is not None:
                    with self._cond:
                        self._cond.notify_all()
                    return
                now_us = int((time.monotonic() - start) * 1e6)
                self._limit_us = max(self._limit_us, now_us)
                if now_us > self.sim_us:
                    self._advance(now_us)  # input first, then the plant in 1 ms steps, replies as they fall due
                wake_us = (self.sim_us // 1000 + 1) * 1000
                for due in (bus.next_due(), imu.next_due()):
                    if due is not None:
                        wake_us = min(wake_us, int(due * 1e6 + 0.999999))
                select.select(fds, [], [], max(0.0, start + wake_us / 1e6 - time.monotonic()))
        except BaseException as exc:  # noqa: BLE001 - reported to run_until
            self.error = exc
            with self._cond:
                self._cond.notify_all()

    def _stall_in_real_time(self, name: str, value: float) -> None:
        """SIM_FW_STALL_MS in real time: the firmware's process is stopped for that long."""
        if name != "SIM_FW_STALL_MS" or not value or self.proc.poll() is not None or self.proc.pid is None:
            return
        self.params.set("SIM_FW_STALL_MS", 0)
        self.link_counters["stalls"] += 1
        os.kill(self.proc.pid, signal.SIGSTOP)
        self._stall_timer = threading.Timer(value / 1000.0, self._continue)
        self._stall_timer.daemon = True
        self._stall_timer.start()

    def _continue(self) -> None:
        if self.proc.poll() is None and self.proc.pid is not None:
            os.kill(self.proc.pid, signal.SIGCONT)

    def _to_fish(self, data: bytes) -> None:
        """Bytes into the fish's link input that nobody waits for (garbage, echoes): what does not fit is lost."""
        sent = self.links["link"].write_some(data)
        self.link_counters["dropped"] += len(data) - sent

    def _to_fish_from_host(self, data: bytes = b"") -> bool:
        """Host bytes into the fish's link input, never blocking the simulation: what the input cannot take now
        waits in a bounded buffer (as in a USB-serial adapter) and goes on the next call; True if any went."""
        pending = self._host_tx
        if data:
            pending += data
            excess = len(pending) - HOST_TX_BUFFER
            if excess > 0:
                del pending[:excess]  # the oldest bytes are lost, as an overrun adapter loses them
                self.link_counters["host_dropped"] += excess
        if not pending:
            return False
        sent = self.links["link"].write_some(pending)
        if sent:
            del pending[:sent]
        return sent > 0

    def _inject_garbage(self) -> None:
        rate = self.params["SIM_LINK_GARBAGE_BPS"]
        elapsed_us = self.sim_us - self._garbage_t_us
        self._garbage_t_us = self.sim_us
        if not rate:
            self._garbage_due = 0.0
            return
        self._garbage_due += rate * elapsed_us / 1e6
        n = int(self._garbage_due)
        if n:
            self._garbage_due -= n
            self.link_counters["garbage"] += n
            self._to_fish(self.link_rng.randbytes(n))

    def _pump_inputs(self, pending: tuple[bool, bool, bool] = (True, True, True)) -> None:
        """Read what the firmware wrote to its dxl, imu and link ports (those `pending` says may hold bytes) and
        hand it on: to the servos, the IMU, the host side (and a bridged host)."""
        now = self.sim_us / 1e6
        data = self.links["dxl"].read() if pending[0] else b""
        if data:
            self.bus.feed(data, now)
        data = self.links["imu"].read() if pending[1] else b""
        if data:
            self.imu.feed(data, now)
        data = self.links["link"].read() if pending[2] else b""
        if self.bridge is not None:
            incoming = self.bridge.read()
            if incoming or self._host_tx:
                self._to_fish_from_host(incoming)
            if data:  # as a radio or a UART with no reader: what the host side does not take is lost, counted
                sent = self.bridge.write_some(data)  # (a blocking write stalled the simulation: sim serve, issue 36)
                self.link_counters["bridge_lost"] += len(data) - sent
        if data:
            self.link_bytes_from_fish += len(data)
            if self.params["SIM_LINK_ECHO"]:
                self.link_counters["echoed"] += len(data)
                self._to_fish(data)
            msgs = self.stream.feed(data)
            if msgs:
                with self._cond:
                    self.received.extend((now, m) for m in msgs)
                    self.received_count += len(msgs)

    def _await_firmware_bytes(self, written: list[int]) -> None:
        """Read on until every byte the firmware says it wrote (its clock request's counts) has come through
        its pty: what it sent before the request is then handled at this instant of sim time, every run. A port
        with nothing new is not read (no empty read a round trip); a bridged host is read every time."""
        deadline = None
        pending = self._unread(written)
        while True:
            if any(pending) or self.bridge is not None:
                self._pump_inputs(pending if self.bridge is None else (True, True, True))
            pending = self._unread(written)
            if not any(pending):
                return
            if deadline is None:
                deadline = time.monotonic() + 1.0
            left = deadline - time.monotonic()
            if left <= 0:
                self.lockstep_late += 1
                return
            select.select([link.master for link, p in zip(self._counted_links, pending, strict=True) if p], [], [],
                          left)

    def _unread(self, written: list[int]) -> tuple[bool, ...]:
        """For each counted port: has the firmware written bytes (by its request's count) not read here yet?"""
        return tuple(0 < (count - link.read_total) & COUNT_MASK < 1 << 29
                     for link, count in zip(self._counted_links, written, strict=True))

    def _advance(self, target_us: int, until_io: bool = False, written: list[int] | None = None) -> None:
        if written is None:
            self._pump_inputs()
        else:
            self._await_firmware_bytes(written)
        bus, imu, links = self.bus, self.imu, self.links
        dxl_link, imu_link = links["dxl"], links["imu"]
        while self.sim_us < target_us:
            limit = self._limit_us  # an int read: no lock needed unless we have to wait
            if self.sim_us >= limit:
                with self._cond:
                    while self.sim_us >= self._limit_us and not self._stop.is_set():
                        self._parked = True
                        self._cond.notify_all()
                        self._cond.wait(0.1)
                    self._parked = False
                    limit = self._limit_us
                if self._stop.is_set():
                    return
            to_boundary = 1000 - self.sim_us % 1000
            step = min(to_boundary, target_us - self.sim_us, limit - self.sim_us)
            if until_io:
                for due in (bus.next_due(), imu.next_due()):
                    if due is not None:
                        step = min(step, max(1, int(due * 1e6 + 0.999999) - self.sim_us))
            elif step == to_boundary and not self.record_goals:
                step = self._quiet_until(min(target_us, limit)) - self.sim_us
            self.sim_us += step
            now = self.sim_us / 1e6
            bus.advance(now)
            imu.advance(now)
            wrote = False
            out = bus.poll(now)
            if out:
                dxl_link.write(out)
                wrote = True
            out = imu.poll(now)
            if out:
                imu_link.write(out)
                wrote = True
            if self.host_heartbeat and self.sim_us >= self._next_heartbeat_us:
                self._next_heartbeat_us = self.sim_us + 1_000_000
                beat = self.host_frame("HEARTBEAT", spec_version_major=fishlink.VERSION[0],
                                       spec_version_minor=fishlink.VERSION[1], spec_hash=fishlink.SPEC_HASH,
                                       sender="HOST")
                with self._cond:
                    self._outbox.append((self.sim_us, beat))
            if self.record_goals:
                s2 = bus.servos[1]
                t = s2.table
                self.goals.append((now, t.get("OPERATING_MODE") if s2.torque_on else 0, t.get("GOAL_POSITION"),
                                   s2.present_position(), t.get("GOAL_VELOCITY")))
            if self._outbox:
                wrote = self._deliver() or wrote
            elif self._host_tx:
                wrote = self._to_fish_from_host() or wrote
            self._inject_garbage()
            if until_io and wrote:
                until_io = False  # deliver what else falls due in this millisecond, then stop there
                target_us = min(target_us, (self.sim_us // 1000 + 1) * 1000)
        if self.sim_us >= self._limit_us:  # run_until may be done (lockstep: it also waits for the park)
            with self._cond:
                self._cond.notify_all()

    def _quiet_until(self, end_us: int) -> int:
        """The last whole millisecond, up to end_us, that the per-millisecond loop can jump to in one go: no
        device reply, host frame, heartbeat or IMU update falls due before it (so one run of plant steps
        gives what stepping 1 ms at a time would). Rounded down where in doubt: stopping early is safe."""
        boundary = (self.sim_us // 1000 + 1) * 1000
        horizon = end_us
        for t_s in (self.bus.next_due(), self.imu.next_due(), self.imu.next_change()):
            if t_s is not None:
                horizon = min(horizon, int(t_s * 1e6) // 1000 * 1000)
        if self.host_heartbeat:
            horizon = min(horizon, -(-self._next_heartbeat_us // 1000) * 1000)
        with self._cond:
            if self._outbox:
                horizon = min(horizon, -(-self._outbox[0][0] // 1000) * 1000)
        return max(boundary, horizon // 1000 * 1000)

    def _deliver(self) -> bool:
        with self._cond:
            due = [f for t, f in self._outbox if t <= self.sim_us]
            self._outbox = [(t, f) for t, f in self._outbox if t > self.sim_us]
        for frame in due:
            self._to_fish_from_host(frame)
        return bool(due)
