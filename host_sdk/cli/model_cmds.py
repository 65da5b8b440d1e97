"""crankfish model: the paper's models as tools (required torque, open-loop calibration)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from hil_sim import plots
from host_sdk.cli.base import Finite, cli


@cli.group("model")
def model_group() -> None:
    """The paper's models as tools."""


@model_group.command("torque")
@click.option("--mode", type=click.Choice(["symmetric", "asymmetric"]), required=True, help="mechanism mode")
@click.option("--freq-hz", type=Finite(0.05, 10), default=1.0, show_default=True, help="tail-beat frequency")
@click.option("--theta2-deg", type=Finite(-180, 180), default=90.0, show_default=True,
              help="motor-2 angle in asymmetric mode (the paper's model figure uses +90)")
@click.option("--variant", type=click.Choice(["paper", "paper_literal", "extended"]), default="paper",
              show_default=True, help="tail model variant (paper: added mass rho pi D^2/4)")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="write the figures to this file")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="write the figure (PNG), both modes")
def model_torque(mode: str, freq_hz: float, theta2_deg: float, variant: str, json_path: str | None,
                 plot_path: str | None) -> None:
    """Motor torque the paper's elastic-tail model needs (Fig. 'required motor torque'): peaks and the share
    of the XC430's speed-torque envelope they use."""
    from hil_sim.plant.tail import estimate_torque

    est = estimate_torque(mode, freq_hz, math.radians(theta2_deg), variant)
    summary = est.summary()
    share1, share2 = est.envelope_share()
    click.echo(f"{mode} mode, {freq_hz:g} Hz" + (f", theta2 = {theta2_deg:g} deg" if mode == "asymmetric" else "")
               + f", tail model '{variant}'")
    click.echo(f"  peak tau1 = {summary['peak_tau1_nm']:.3f} N m  ({100 * share1:.0f} % of the XC430 envelope at "
               f"{60 * freq_hz:.0f} rpm)")
    rpm2 = 60 * freq_hz if mode == "symmetric" else 0
    click.echo(f"  peak tau2 = {summary['peak_tau2_nm']:.3f} N m  ({100 * share2:.0f} % of the envelope "
               f"at {rpm2:.0f} rpm)")
    click.echo(f"  peak wire moment {summary['peak_m_wire_nm']:.3f} N m, tail amplitude "
               f"{math.degrees(summary['theta_a_amplitude_rad']):.1f} deg; stall torque 1.6 N m at 12 V")
    if json_path:
        Path(json_path).write_text(json.dumps(summary, indent=1) + "\n")
    if plot_path:
        plots.torque_plot(freq_hz, math.radians(theta2_deg), variant, plot_path)
        click.echo(f"  figure: {plot_path}")


@model_group.command("calibrate")
@click.option("--sweep", is_flag=True, help="also search the calibration grid (about a minute)")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="write the figures to this file")
def model_calibrate(sweep: bool, json_path: str | None) -> None:
    """Run the plant open loop (symmetric 1 Hz, asymmetric -90 deg) and compare it with the paper."""
    from hil_sim.plant import calibrate

    figures, sym, turn = calibrate.paper_comparison()
    click.echo(f"{'figure':<46} {'paper':>8} {'plant':>8} {'diff':>7} {'tol':>5}")
    for f in figures:
        click.echo(f"{f.name:<46} {f.paper:8.3f} {f.plant:8.3f} {100 * f.diff:+6.1f}% {100 * f.tolerance:4.0f}% "
                   f"{'ok' if f.ok else 'OUTSIDE'}")
    click.echo(f"distance in 11 s from rest: {sym['distance_11s_m']:.2f} m (paper 3.75 m); speed on the circle "
               f"{turn['speed_on_circle_mps']:.3f} m/s (paper 0.25); roll and pitch: outside a planar model")
    click.echo(f"worst figure uses {100 * calibrate.worst_share(figures):.0f} % of its tolerance")
    if sweep:
        click.echo("calibration grid (worst share of tolerance, parameters):")
        for share, values in calibrate.sweep():
            click.echo(f"  {100 * share:5.0f} %  {values}")
    if json_path:
        Path(json_path).write_text(json.dumps({"figures": [f.__dict__ for f in figures], "symmetric": sym,
                                               "turning": turn}, indent=1) + "\n")


@model_group.command("fit")
@click.argument("log", required=False, type=click.Path(exists=True, dir_okay=False))
@click.option("--paper", is_flag=True, help="fit to the paper's table instead of a log")
@click.option("--truth", "truth_csv", type=click.Path(exists=True, dir_okay=False),
              help="a ground-truth track (CSV: t, x, y, psi[, tip_x, tip_y]), as motion capture gives it")
@click.option("--fit", "names", default=",".join(("C_Dx", "head_yaw_inertia_kgm2", "efficiency")),
              show_default=True, help="plant parameters to fit (comma-separated, hil_sim/plant/params.json)")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True, help="the fitted plant file")
@click.option("--workers", type=click.IntRange(1, 256), default=None, help="parallel trial runs (default: cores)")
@click.option("--scheduler", metavar="tcp://HOST:8786", help="farm the trial runs out to this Dask cluster")
@click.option("--max-iterations", type=click.IntRange(1, 100), default=8, show_default=True)
@click.option("--start", "start_path", type=click.Path(exists=True, dir_okay=False),
              help="a plant file to start from (an earlier fit): its values begin the fit, or stay fixed")
def model_fit(log: str | None, paper: bool, truth_csv: str | None, names: str, out_path: str, workers: int | None,
              scheduler: str | None, max_iterations: int, start_path: str | None) -> None:
    """Fit plant parameters to a recorded run (its MCAP log, or NAME_truth.csv, and optionally a motion-capture
    track) or, with --paper, to the paper's table: the commands replayed through the whole stack, the figures'
    squared relative errors minimised (scipy.optimize.least_squares). Use the result with --plant PATH or
    sim://?plant=PATH."""
    import sys

    from hil_sim import fit as ft
    from host_sdk.cli.base import CliError, write_file
    from host_sdk.client import Fish

    if paper == (log is not None):
        raise click.UsageError("give a LOG or --paper (one of them)")
    chosen = tuple(n.strip() for n in names.split(",") if n.strip())
    kwargs = {"client": Fish, "workers": workers, "scheduler": scheduler, "max_iterations": max_iterations,
              "progress": lambda line: click.echo(f"  {line}", err=True)}
    try:
        if start_path:
            from hil_sim.sil import load_plant

            try:
                kwargs["start"] = load_plant(start_path)
            except ValueError as exc:
                raise click.BadParameter(str(exc), param_hint="--start") from None
        ft.check_names(chosen)
        result = ft.fit_paper(chosen, **kwargs) if paper else ft.fit_log(log, truth_csv, chosen, **kwargs)
    except ft.FitError as exc:
        raise click.BadParameter(str(exc)) from None
    except OSError as exc:
        raise CliError(f"model fit: {exc}") from None
    for line in ft.report(result):
        click.echo(line)
    write_file(out_path, ft.plant_json(result))
    click.echo(f"plant file: {out_path} (use it with --plant {out_path} or sim://?plant={out_path})", file=sys.stdout)
