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
@click.option("--cycles", type=click.IntRange(GC_EVERY, 1_000_000), default=10_000, show_default=True,
              help=f"cycles timed per run (at least {GC_EVERY}: one scheduled collection)")
@click.option("--runs", type=click.IntRange(1, 20), default=3, show_default=True)
@click.option("--soak-cycles", type=click.IntRange(0, 10_000_000), default=360_000, show_default=True,
              help="cycles swum before the fragmentation figure (360000: an hour at 100 Hz; 0: none)")
@click.option("--imports", "with_imports", is_flag=True,
              help="also the heap each firmware module's code takes, and one Firmware object (JSON: imports)")
@click.option("--instructions", "with_instructions", is_flag=True,
              help="also the boards' cycle from callgrind's instruction counts of a cycle and of a pystone, which "
                   "the machine's load does not move, and callgrind's cache and branch model of a cycle and of a "
                   "pystone (needs valgrind; JSON: instructions, boards' *_by_instructions, cache_model)")
def bench_firmware(boards: tuple[str, ...], json_path: str | None, cycles: int, runs: int, soak_cycles: int,
                   with_imports: bool, with_instructions: bool) -> None:
    """The control cycle under the MicroPython unix port (median, p99, bytes allocated, heap peak) and its
    projection on STM32H7, ESP32 and RP2040 by the pystone ratio measured in the same run (method and error
    bars: hil_sim/firmware_bench.py), and the heap's largest free block after an hour of swimming."""
    import subprocess

    from hil_sim import firmware_bench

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
