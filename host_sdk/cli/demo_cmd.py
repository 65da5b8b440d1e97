"""crankfish demo: the main job, the paper's three experiments through the whole stack, with a table and plots."""

from __future__ import annotations

from pathlib import Path

import click

from hil_sim import plots
from host_sdk.cli.base import CliError, cli
from host_sdk.cli.sim_cmds import print_comparison, run_with_progress
from protocol import selfcheck


@cli.command("demo")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="crankfish-demo", show_default=True,
              help="where the plots and logs go")
@click.option("--runtime", type=click.Choice(["micropython", "cpython"]), default="micropython", show_default=True,
              help="what runs the firmware")
def demo(out_dir: str, runtime: str) -> None:
    """The main job: the paper's forward, turn and heading experiments through the whole stack (firmware
    under the MicroPython unix port, emulated servos and IMU, the plant), in lockstep; a table of paper vs
    SIL, plots and logs."""
    from hil_sim import scenario as sc

    out = Path(out_dir)
    checked, failed = selfcheck.host_vector_check()
    click.echo(f"protocol self-check: {checked} golden vectors through the host codecs, {failed} failed")
    results = []
    for name in ("forward", "turn", "heading"):
        result = run_with_progress(sc, name, out / "runs" / name, runtime)
        sc.write_logs(result, out / "logs")
        results.append(result)
    ok = print_comparison(results)
    paths = plots.scenario_plots({r.name: r for r in results}, out)
    click.echo("plots: " + ", ".join(str(p) for p in paths))
    click.echo(f"logs: {out / 'logs'}")
    click.echo("roll and pitch (< 0.16 rad in the paper) are outside the planar model")
    if not ok or failed:
        raise CliError("some figures are outside their tolerance")
