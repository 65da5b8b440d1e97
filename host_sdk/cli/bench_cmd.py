"""crankfish bench: the firmware's budget on the boards labs put in a fish."""

from __future__ import annotations

import json

import click

from firmware_py.app import GC_EVERY
from host_sdk.cli.base import CliError, cli, write_file


@cli.group("bench")
def bench_group() -> None:
    """Measurements (not tests): what the firmware costs."""


@bench_group.command("firmware")
@click.option("--board", "boards", multiple=True, type=click.Choice(["stm32h7", "esp32", "rp2040"]),
              help="only this board (repeatable; default: all)")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="write the figures to this file")
@click.option("--cycles", type=click.IntRange(GC_EVERY, 1_000_000), default=None,
              help=f"cycles timed per run (at least {GC_EVERY}: one scheduled collection) [default: 10000; 2000 on a "
                   "--device, whose heap holds their times]")
@click.option("--runs", type=click.IntRange(1, 20), default=None, help="cycle runs [default: 3; 1 on a --device]")
@click.option("--soak-cycles", type=click.IntRange(0, 10_000_000), default=None,
              help="cycles swum before the fragmentation figure (360000: an hour at 100 Hz; 0: none) [default: "
                   "360000; 0 on a --device, where an hour of cycles takes most of an hour]")
@click.option("--device", "device", metavar="PORT",
              help="measure on the board at PORT instead (mpremote interrupts what runs there, a fish's loop too, "
                   "then runs the cycle self-test and pystone from a folder of this host mounted on the board; "
                   "nothing is written to its flash). --board names it")
@click.option("--resume", is_flag=True, help="--device: no soft reset on connect (needed for the unix port)")
@click.option("--mpy", "compile_mpy", is_flag=True, help="--device: .mpy files compiled with mpy-cross (with --march)")
@click.option("--march", type=click.Choice(["x64", "armv6m", "armv7m", "armv7emsp", "armv7emdp", "xtensawin"]),
              help="--device: the board's architecture for mpy-cross (armv6m: RP2040, xtensawin: ESP32, "
                   "armv7emdp: STM32H7)")
@click.option("--imports", "with_imports", is_flag=True,
              help="also the heap each firmware module's code takes, and one Firmware object (JSON: imports)")
@click.option("--instructions", "with_instructions", is_flag=True,
              help="also the boards' cycle from callgrind's instruction counts of a cycle and of a pystone, which "
                   "the machine's load does not move, and callgrind's cache and branch model of a cycle and of a "
                   "pystone (needs valgrind; JSON: instructions, boards' *_by_instructions, cache_model)")
def bench_firmware(boards: tuple[str, ...], json_path: str | None, cycles: int | None, runs: int | None,
                   soak_cycles: int | None, device: str | None, resume: bool, compile_mpy: bool, march: str | None,
                   with_imports: bool, with_instructions: bool) -> None:
    """The control cycle under the MicroPython unix port (median, p99, bytes allocated, heap peak) and its
    projection on STM32H7, ESP32 and RP2040 by the pystone ratio measured in the same run (method and error
    bars: hil_sim/firmware_bench.py), and the heap's largest free block after an hour of swimming. With --device,
    the same cycle and pystone measured on a board instead: what settles a projection."""
    import subprocess

    from hil_sim import firmware_bench

    if device is not None:
        _bench_device(device, boards, json_path, cycles, runs, soak_cycles, resume, compile_mpy, march,
                      with_imports or with_instructions)
        return
    if resume or compile_mpy or march:
        raise click.UsageError("--resume, --mpy and --march are for a --device")
    cycles = 10_000 if cycles is None else cycles
    runs = 3 if runs is None else runs
    soak_cycles = firmware_bench.SOAK_CYCLES if soak_cycles is None else soak_cycles
    try:
        figures = firmware_bench.measure(runs=runs, cycles=cycles, soak_cycles=soak_cycles)
        if with_imports:
            figures["imports"] = firmware_bench.measure_imports()
        if with_instructions:
            counts = firmware_bench.measure_instructions()
            if counts is None:
                raise CliError("bench firmware --instructions: valgrind is not installed")
            firmware_bench.project_instructions(counts, figures)
            figures["cache_model"] = firmware_bench.cache_model()
    except (FileNotFoundError, ValueError, subprocess.CalledProcessError) as exc:
        raise CliError(f"bench firmware: {exc}") from None
    if boards:
        figures["boards"] = {k: v for k, v in figures["boards"].items() if k in boards}
    for line in firmware_bench.table(figures):
        click.echo(line)
    if with_imports:
        for line in firmware_bench.imports_table(figures["imports"]):
            click.echo(line)
    if json_path:
        write_file(json_path, json.dumps(figures, indent=1) + "\n")


def _bench_device(device: str, boards: tuple[str, ...], json_path: str | None, cycles: int | None, runs: int | None,
                  soak_cycles: int | None, resume: bool, compile_mpy: bool, march: str | None,
                  host_only: bool) -> None:
    """bench firmware --device: the board's own figures (hil_sim.board_bench)."""
    from hil_sim import board_bench

    if host_only:
        raise click.UsageError("--imports and --instructions measure the unix port: not with --device")
    if len(boards) > 1:
        raise click.UsageError("--device measures one board: give --board at most once")
    try:
        figures = board_bench.measure_on_device(
            device, runs=1 if runs is None else runs, cycles=board_bench.DEVICE_CYCLES if cycles is None else cycles,
            soak_cycles=soak_cycles or 0, resume=resume, compile_mpy=compile_mpy, march=march,
            board=boards[0] if boards else None)
    except board_bench.BoardBenchError as exc:
        raise CliError(f"bench firmware: {exc}") from None
    for line in board_bench.device_table(figures):
        click.echo(line)
    if json_path:
        write_file(json_path, json.dumps(figures, indent=1) + "\n")
