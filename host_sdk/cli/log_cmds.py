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
@click.argument("log_file", type=click.Path(exists=True, dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False),
              help="where the PNG files go (default: the log's folder)")
def log_plot(log_file: str, out_dir: str | None) -> None:
    """The demo's plots (trajectory, heading, tail angle and loads) from a log written by sim run / demo: its
    MCAP file, or its NAME_truth.csv (with NAME_telemetry.csv and NAME_events.csv beside it)."""
    from hil_sim import logs, scenario

    path = Path(log_file)
    csv_log = path.name.endswith(".csv")
    try:
        truth, telemetry, samples = logs.read_csv(path) if csv_log else logs.read_mcap(path)
    except Exception as exc:  # a corrupt or foreign file: one line, not a traceback
        kind = "CSV" if csv_log else "MCAP"
        raise CliError(f"{log_file}: cannot read it as a crankfish {kind} log ({exc})") from None
    name = path.name[:-len("_truth.csv")] if csv_log else path.stem
    result = scenario.Result(name, {}, truth,
                             [(t, fishlink.Message("TELEMETRY", f, f.get("seq", 0))) for t, f in telemetry],
                             [(t, fishlink.Message("HEADING_SAMPLE", f, f.get("seq", 0))) for t, f in samples])
    kind = "heading" if name.startswith("heading") else "forward" if name == "forward" else name
    out = Path(out_dir) if out_dir is not None else path.parent
    try:
        paths = plots.scenario_plots({kind: result}, out)
    except OSError as exc:
        raise CliError(f"cannot write the plots to {out}: {exc.strerror or exc}") from None
    click.echo("plots: " + ", ".join(str(p) for p in paths))
