"""crankfish log: the demo's plots again from a run's MCAP log."""

from __future__ import annotations

from pathlib import Path

import click

from hil_sim import plots
from host_sdk.cli.base import CliError, cli
from protocol import fishlink


@cli.group("log")
def log_group() -> None:
    """Run logs (MCAP, viewable in Foxglove)."""


@log_group.command("plot")
@click.argument("mcap_file", type=click.Path(exists=True, dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=".", show_default=True,
              help="where the PNG files go")
def log_plot(mcap_file: str, out_dir: str) -> None:
    """The demo's plots (trajectory, heading, tail angle and loads) from a log written by sim run / demo."""
    from hil_sim import logs, scenario

    try:
        truth, telemetry, samples = logs.read_mcap(Path(mcap_file))
    except Exception as exc:  # a corrupt or foreign file: one line, not a traceback
        raise CliError(f"{mcap_file}: cannot read it as a crankfish MCAP log ({exc})") from None
    name = Path(mcap_file).stem
    result = scenario.Result(name, {}, truth,
                             [(t, fishlink.Message("TELEMETRY", f, f.get("seq", 0))) for t, f in telemetry],
                             [(t, fishlink.Message("HEADING_SAMPLE", f, f.get("seq", 0))) for t, f in samples])
    kind = "heading" if name.startswith("heading") else "forward" if name == "forward" else name
    paths = plots.scenario_plots({kind: result}, Path(out_dir))
    click.echo("plots: " + ", ".join(str(p) for p in paths))
