"""crankfish sim: emulated devices on ptys, a simulated fish in real time, scenarios and the fault matrix."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from host_sdk.cli.base import (
    FAULT_HELP,
    CliError,
    Finite,
    cli,
    fault_params,
    foxglove_option,
    interrupted,
    start_foxglove,
    table,
    until_signal,
    write_file,
)
from host_sdk.client import Fish


@cli.group("sim")
def sim_group() -> None:
    """Simulated hardware: servo bus and IMU emulators on pseudo-terminals."""


def serve_device(server, what: str) -> None:
    """An emulator on its pty until Ctrl-C or SIGTERM (or until it fails); this process serves only it, ahead of
    its neighbours where the system allows (a DeviceServer made with realtime=True)."""
    server.start()
    click.echo(f"{what} on {server.path} ({server.pty.slave_path}); Ctrl-C or SIGTERM to stop", err=True)
    try:
        until_signal(lambda: None if server.error is None else f"{what} failed: {server.error!r}")
    finally:
        server.stop()
    click.echo(f"{what}: stopped", err=True)


def claim_link_path(link: str) -> None:
    """--link must be free or a stale pty link (replaced); a file or anything else is a usage error, untouched."""
    from hil_sim.pty import LinkPathError, claim_link

    try:
        claim_link(Path(link))
    except LinkPathError as exc:
        raise click.BadParameter(str(exc), param_hint="--link") from None


def plant_option(f):
    return click.option("--plant", type=click.Path(dir_okay=False),
                        help="a plant file: parameters overriding hil_sim/plant/params.json (e.g. from model fit)")(f)


def plant_values(path: str | None) -> dict:
    """The --plant file's overrides (a bad one is a usage error naming it)."""
    if path is None:
        return {}
    from hil_sim.sil import load_plant

    try:
        return load_plant(path)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--plant") from None


def _parse_ids(text: str) -> list[int]:
    try:
        ids = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of IDs", param_hint="--ids") from None
    if not ids or any(not 0 <= i <= 252 for i in ids) or len(set(ids)) != len(ids):
        raise click.BadParameter(f"{text!r}: IDs must be distinct, 0..252", param_hint="--ids")
    return ids


@sim_group.command("bus")
@click.option("--link", required=True, type=click.Path(dir_okay=False), help="symlink to publish the bus pty at")
@click.option("--ids", default="1,2", show_default=True, help="servo IDs on the bus")
@click.option("--fault", "faults", multiple=True, metavar="NAME=VALUE", help=FAULT_HELP)
def sim_bus(link: str, ids: str, faults: tuple[str, ...]) -> None:
    """Emulate XC430-T150BB-T servos (DYNAMIXEL 2.0) on a pty until Ctrl-C."""
    from hil_sim.server import DeviceServer
    from hil_sim.servo_bus import ServoBus

    id_list = _parse_ids(ids)
    claim_link_path(link)
    bus = ServoBus(id_list, fault_params(faults))
    bus.warm_up()  # compiled before the link appears: a client that finds the link gets answers at once
    serve_device(DeviceServer(bus, link, "bus", realtime=True), f"servo bus (IDs {','.join(map(str, id_list))})")


@sim_group.command("imu")
@click.option("--link", required=True, type=click.Path(dir_okay=False), help="symlink to publish the IMU pty at")
@click.option("--heading-deg", default=0.0, show_default=True, type=Finite(-360, 360),
              help="compass heading the IMU reports")
@click.option("--fault", "faults", multiple=True, metavar="NAME=VALUE", help=FAULT_HELP)
def sim_imu(link: str, heading_deg: float, faults: tuple[str, ...]) -> None:
    """Emulate a BNO055 in UART mode on a pty until Ctrl-C."""
    from hil_sim.bno055 import EmulatedBno055
    from hil_sim.server import DeviceServer

    claim_link_path(link)
    imu = EmulatedBno055(fault_params(faults), heading_deg=heading_deg)
    serve_device(DeviceServer(imu, link, "imu", realtime=True), f"BNO055 (heading {heading_deg:g} deg)")


SERVE_HISTORY_S = 60.0  # sim serve keeps this much ground truth, and this many frames: memory stays flat
SERVE_MAX_MESSAGES = 10_000


@sim_group.command("serve")
@click.option("--link", required=True, type=click.Path(dir_okay=False), help="symlink for the fish's host link")
@click.option("--runtime", type=click.Choice(["micropython", "cpython"]), default="micropython", show_default=True)
@click.option("--fault", "faults", multiple=True, metavar="NAME=VALUE", help=FAULT_HELP)
@click.option("--key", "key_path", type=click.Path(dir_okay=False),
              help="a keyed fish: it takes only frames signed with this key file")
@click.option("--firmware-dir", type=click.Path(file_okay=False),
              help="run no firmware here: publish the servo bus, the IMU and the firmware's end of the link as ptys "
                   "in this folder with a config for `micropython -m firmware_py --config DIR/board.json`")
@plant_option
@foxglove_option
def sim_serve(link: str, runtime: str, faults: tuple[str, ...], key_path: str | None, firmware_dir: str | None,
              plant: str | None, foxglove: str | None) -> None:
    """A simulated fish in real time whose host link is a pty: drive it with `crankfish swim --port LINK ...`,
    `crankfish console --port LINK` or host_sdk.connect(LINK). Runs until Ctrl-C or SIGTERM."""
    import contextlib
    import tempfile

    from hil_sim.server import realtime_scheduling
    from hil_sim.sil import LockstepSil
    from host_sdk.client import load_key

    params = fault_params(faults)
    claim_link_path(link)
    try:
        fish_key = load_key(key_path) if key_path else None
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--key") from None
    folder = contextlib.nullcontext(firmware_dir) if firmware_dir else \
        tempfile.TemporaryDirectory(prefix="crankfish-serve-")
    with folder as tmp:
        realtime_scheduling()  # this process serves only the fish, as `sim bus` its servos (nice -10, GC frozen)
        sil = LockstepSil(tmp, runtime=runtime, params=params, realtime=True, bridge=link, host_heartbeat=False,
                          history_s=SERVE_HISTORY_S, max_messages=SERVE_MAX_MESSAGES, fish_key=fish_key,
                          external_firmware=firmware_dir is not None, plant=plant_values(plant))
        keyed = f" --key {key_path}" if key_path else ""
        if firmware_dir:
            click.echo(f"simulated servos, IMU and plant in {firmware_dir}: start the firmware with `micropython -m "
                       f"firmware_py --config {sil.config_path}`", err=True)
        where = "your firmware" if firmware_dir else f"firmware on {runtime}"
        click.echo(f"simulated fish on {link}: connect with --port {link}{keyed} ({where}); Ctrl-C to stop", err=True)
        live = start_foxglove(foxglove)
        feeder = SilFeeder(sil, live) if live is not None else None

        def stopped() -> str | None:
            if sil.proc.poll() is None and sil.error is None:
                return None
            return "the simulated fish stopped: " + (repr(sil.error) if sil.error else "the firmware exited")

        try:
            until_signal(stopped)
        finally:
            if feeder is not None:
                feeder.close()
                live.close()
            sil.close()
    click.echo("simulated fish: stopped", err=True)


@sim_group.command("params")
def sim_params() -> None:
    """List the SIM_* parameters (faults and simulated hardware)."""
    from hil_sim.params import PARAMS

    rows = [(p.name, f"{p.default:g}", p.unit or "-", f"{p.min:g} .. {p.max:g}", p.doc) for p in PARAMS]
    for line in table(("name", "default", "unit", "range", "what"), rows, "<><<<"):
        click.echo(line)




class SilFeeder:
    """Feeds a live Foxglove view from a running simulation: the fish's frames as they come, the plant's pose
    at 50 Hz (ground truth), from a thread of its own."""

    PERIOD_S = 0.02

    def __init__(self, sil, live):
        import threading

        self.sil, self.live = sil, live
        self._stop = threading.Event()
        self._seen = 0
        self._thread = threading.Thread(target=self._run, name="foxglove-feed", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.PERIOD_S):
            new, self._seen = self.sil.messages_since(self._seen)
            for msg in new:
                self.live.message(msg)
            _, x, y, psi, tail = self.sil.plant.pose()
            self.live.pose(x, y, psi, tail)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


def _scenario_list() -> str:
    """Every named scenario with its one-line doc, as a help epilog click does not rewrap."""
    import json as _json
    from importlib import resources

    files = sorted((p for p in resources.files("hil_sim.scenarios").iterdir() if p.name.endswith(".json")),
                   key=lambda p: p.name)
    rows = [(p.name[:-5], _json.loads(p.read_text()).get("doc", "").split(" (")[0]) for p in files]
    width = max(len(name) for name, _ in rows)
    lines = [f"  {name:<{width}}  {doc}" for name, doc in rows]
    return "\b\nNamed scenarios:\n" + "\n".join(lines) + "\n\nThe fault matrix (26 cases): crankfish sim matrix."


@sim_group.command("run", epilog=_scenario_list())
@click.argument("scenario")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="write the metrics to this file")
@click.option("--runtime", type=click.Choice(["micropython", "cpython"]), default="micropython", show_default=True,
              help="what runs the firmware")
@click.option("--fault", "faults", multiple=True, metavar="NAME=VALUE", help=FAULT_HELP)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="keep the run's files (logs, config) here")
@click.option("--seed", type=click.IntRange(0, 2**31 - 1), default=0, show_default=True,
              help="seed of the simulated noise and faults")
@click.option("--realtime", is_flag=True, help="pace the simulation on wall time (default: lockstep, flat out)")
@plant_option
@click.option("--heap-kib", type=click.IntRange(16, 1 << 20), default=None,
              help="the MicroPython heap of the firmware (KiB; default 512, what a board gives it)")
@click.option("--board", "board", type=click.Path(exists=True, dir_okay=False),
              help="run the firmware as a board does, with this board config (firmware_py/boards/*.json): "
                   "main.py, the board HAL, UARTs and pins from a machine shim; in real time")
@foxglove_option
def sim_run(scenario: str, json_path: str | None, runtime: str, faults: tuple[str, ...], out_dir: str | None,
            seed: int, realtime: bool, plant: str | None, heap_kib: int | None, board: str | None,
            foxglove: str | None) -> None:
    """Run SCENARIO through the whole stack in lockstep: a named scenario (see the list below) or any scenario
    file (PATH.json; format: hil_sim/scenarios/README.md). A scenario with an `expect` block prints its
    verdict and exits 1 when the expectation is not met; --json writes the metrics, with a timeline every
    0.1 s (telemetry beside ground truth)."""
    import tempfile

    from hil_sim import scenario as sc

    try:
        spec = sc.load(scenario)
    except sc.ScenarioError as exc:
        raise click.BadParameter(str(exc), param_hint="SCENARIO") from None
    fault_params(faults)  # validate before starting anything
    overrides = plant_values(plant)
    if board is not None:
        from hil_sim.sil import BoardRun

        if runtime != "micropython":
            raise click.BadParameter("a board config runs the firmware on micropython", param_hint="--board")
        try:
            BoardRun.read_config(Path(board))
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--board") from None
    name = spec["name"]
    live = start_foxglove(foxglove)

    def watched(link) -> Fish:
        fish = Fish(link)
        live.attach(fish)
        return fish

    from hil_sim.sil import FirmwareDiedError

    try:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(out_dir) if out_dir else Path(tmp)
            result = run_with_progress(sc, spec, work / name, runtime, faults, seed, realtime,
                                       client=Fish if live is None else watched, plant=overrides,
                                       heap_kib=heap_kib, board=board)
            if out_dir:
                sc.write_logs(result, Path(out_dir))
    except FirmwareDiedError as exc:
        last = [line for line in str(exc).splitlines() if line.strip()]
        where = (f" (its traceback: {exc.output})" if out_dir and exc.output is not None
                 else " (--out DIR keeps its traceback)" if exc.output is not None else "")
        raise CliError(f"{name}: the firmware died: {last[-1].strip() if last else exc}{where}") from None
    finally:
        if live is not None:
            live.close()
    m = result.metrics
    if result.comparison():
        print_comparison([result])
    else:
        click.echo(f"  {name}: {_speed(m)}, firmware on {m['firmware_runtime']}")
    if "failsafe_after_s" in m:
        click.echo(f"  failsafe {m['cause']} {m['failsafe_after_s']:.2f} s after the fault; cause reported "
                   f"{m['cause_reported']}, propulsion stopped {m.get('propulsion_stopped')}, motor 2 neutral "
                   f"{m.get('motor2_neutral')}, held {m.get('held_until_end')}")
    if json_path:
        write_file(json_path, json.dumps(m, indent=1) + "\n")
    if "expect" in m:
        verdict = m["expect"]
        click.echo(f"  expected: {verdict['expected']}")
        click.echo(f"  observed: {verdict['observed']}")
        if not verdict["passed"]:
            raise CliError(f"{name}: the expectation was not met")
        click.echo("  pass")


@sim_group.command("matrix")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="write the rows to this file")
@click.option("--workers", type=click.IntRange(1, 64), default=None, help="cases run at once (default: the cores)")
@click.option("--runtime", type=click.Choice(["micropython", "cpython"]), default="micropython", show_default=True,
              help="what runs the firmware")
@click.option("--seed", type=click.IntRange(0, 2**31 - 1), default=0, show_default=True)
@click.argument("cases", nargs=-1, type=click.Path(dir_okay=False))
def sim_matrix(json_path: str | None, workers: int | None, runtime: str, seed: int, cases: tuple[str, ...]) -> None:
    """Run the fault matrix (every case in hil_sim/scenarios/matrix/, or the CASES given) and print fault ->
    expected -> observed -> seconds -> pass. Exits 1 if a case fails; --json writes a list of
    {name, passed, expected, observed, seconds}."""
    from hil_sim import matrix
    from hil_sim import scenario as sc

    paths = list(cases) or [str(p) for p in sc.matrix_paths()]
    for p in paths:
        try:
            sc.load(p)
        except sc.ScenarioError as exc:
            raise click.BadParameter(str(exc), param_hint="CASES") from None
    with click.progressbar(length=len(paths), label="fault matrix (cases)", file=sys.stderr) as bar:
        rows = matrix.run_matrix(paths, Fish, workers=workers, runtime=runtime, seed=seed,
                                 progress=lambda row: bar.update(1))
    for line in matrix.table(rows):
        click.echo(line)
    if json_path:
        write_file(json_path, json.dumps(rows, indent=1) + "\n")
    failed = [r["name"] for r in rows if not r["passed"]]
    if failed:
        raise CliError(f"{len(failed)} of {len(rows)} cases failed: {', '.join(failed)}")


@sim_group.command("campaign")
@click.argument("campaign_file", type=click.Path(exists=True, dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="results go here, a file per case (a rerun skips finished cases: resume)")
@click.option("--workers", type=click.IntRange(1, 256), default=None, help="local worker processes (default: cores)")
@click.option("--scheduler", metavar="tcp://HOST:8786", help="run on this Dask distributed cluster instead")
@click.option("--runtime", type=click.Choice(["micropython", "cpython"]), default="micropython", show_default=True)
def sim_campaign(campaign_file: str, out_dir: str, workers: int | None, scheduler: str | None, runtime: str) -> None:
    """Run a campaign: the product of its scenarios, seeds, faults, firmware params and plant files, in
    parallel (local processes, or a Dask cluster started with `dask scheduler` / `dask worker`). Prints a
    table; writes OUT/summary.json, OUT/results.csv, plots, and a result file per case. Ctrl-C stops cleanly."""
    from hil_sim import campaign as cp

    try:
        spec = cp.load(campaign_file)
        total = len(cp.expand(spec))
    except cp.CampaignError as exc:
        raise click.BadParameter(str(exc), param_hint="CAMPAIGN_FILE") from None
    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://")):
        raise click.BadParameter(f"{scheduler!r}: expected tcp://HOST:PORT", param_hint="--scheduler")
    done_before = len(cp.finished(Path(out_dir))) if Path(out_dir).exists() else 0
    try:
        with interrupted() as stopping, click.progressbar(length=total, label=f"campaign {spec['name']} (cases)",
                                                          file=sys.stderr) as bar:
            bar.update(min(done_before, total))
            summary = cp.run_campaign(campaign_file, out_dir, Fish, workers=workers, scheduler=scheduler,
                                      runtime=runtime, progress=lambda row: bar.update(1), stop=stopping.is_set)
    except OSError as exc:
        raise CliError(f"campaign: {exc}") from None
    for line in cp.table(summary):
        click.echo(line)
    click.echo(f"results: {Path(out_dir) / 'summary.json'}, {Path(out_dir) / 'results.csv'}, plots in {out_dir}")
    if not summary["complete"]:
        raise CliError(f"stopped: {summary['cases'] - len(summary['results'])} cases not run; run the same command "
                       "again to resume")
    if summary["failed"]:
        raise CliError(f"{summary['failed']} of {summary['cases']} cases failed")


def run_with_progress(sc, name, work: Path, runtime: str, faults: tuple[str, ...] = (), seed: int = 0,
                       realtime: bool = False, client=Fish, plant: dict | None = None, heap_kib: int | None = None,
                       board: str | None = None):
    spec = name if isinstance(name, dict) else sc.load(name)
    duration = spec["duration_s"]
    with click.progressbar(length=int(duration), label=f"{spec['name']:<8} (sim s)", file=sys.stderr) as bar:
        done = [0]

        def progress(t: float, total: float) -> None:
            step = int(t) - done[0]
            if step > 0:
                bar.update(step)
                done[0] += step

        result = sc.run(spec, work, runtime=runtime, faults=faults, progress=progress, seed=seed, realtime=realtime,
                        client=client, plant=plant or None, heap_kib=heap_kib, board=board)
    return result


def _speed(m: dict) -> str:
    """A run's speed: sim time, wall time (from the firmware's start to the end), the real-time factor, and the
    once-a-process load of the compiled plant before it where this run paid it."""
    load = f"; the compiled plant loaded first in {m['load_s']:.2f} s" if m.get("load_s") else ""
    return (f"{m['sim_time_s']:.1f} s simulated in {m['wall_time_s']:.1f} s ({m['realtime_factor']:.1f}x real "
            f"time{load})")


def print_comparison(results) -> bool:
    ok_all = True
    click.echo(f"{'experiment':<46} {'paper':>8} {'SIL':>8} {'diff':>7} {'tol':>5}  pass")
    for r in results:
        for fig, value in r.comparison():
            diff = value / fig.value - 1.0
            if fig.tolerance:
                ok = abs(diff) <= fig.tolerance
                ok_all = ok_all and ok
                mark, tol = ("yes" if ok else "NO"), f"{100 * fig.tolerance:4.0f}%"
            else:
                mark, tol = "(reported)", "  -  "
            click.echo(f"{fig.label:<46} {fig.value:8.3f} {value:8.3f} {100 * diff:+6.1f}% {tol}  {mark}")
        m = r.metrics
        click.echo(f"  {r.name}: {_speed(m)}, firmware on {m['firmware_runtime']}, {m['lost_frames']} telemetry "
                   "frames lost")
    return ok_all
