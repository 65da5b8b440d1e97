"""Driving a fish from the terminal: swim, turn, heading, stop, clear-fault, status, params, telemetry."""

from __future__ import annotations

import json

import click

from host_sdk import client
from host_sdk.cli.base import FREQ_HZ, THETA2_DEG, CliError, cli, connect, port_options, print_status


def drive(port: str, timeout_s: float, action, wait_s: float = 0.0) -> None:
    with connect(port, timeout_s) as fish:
        try:
            action(fish)
            if wait_s:
                fish.wait(wait_s)
        except client.FishError as exc:
            raise CliError(str(exc)) from None
        print_status(fish)


@cli.command("swim")
@port_options
@click.option("--freq-hz", type=FREQ_HZ, required=True, help="tail-beat frequency")
@click.option("--wait-s", type=click.FloatRange(0, 3600), default=0.0, help="then wait this long (fish time)")
def swim_cmd(port: str, timeout_s: float, freq_hz: float, wait_s: float) -> None:
    """Symmetric mode: swim straight."""
    drive(port, timeout_s, lambda f: f.swim(freq_hz), wait_s)


@cli.command("turn")
@port_options
@click.option("--theta2-deg", type=THETA2_DEG, required=True, help="motor-2 angle")
@click.option("--freq-hz", type=FREQ_HZ, default=1.0, show_default=True)
@click.option("--wait-s", type=click.FloatRange(0, 3600), default=0.0, help="then wait this long (fish time)")
def turn_cmd(port: str, timeout_s: float, theta2_deg: float, freq_hz: float, wait_s: float) -> None:
    """Asymmetric mode: turn with motor 2 held at theta2."""
    import math

    drive(port, timeout_s, lambda f: f.turn(math.radians(theta2_deg), freq_hz), wait_s)


@cli.command("heading")
@port_options
@click.option("--target-deg", type=click.FloatRange(-180, 180), required=True, help="heading (CCW, deg)")
@click.option("--freq-hz", type=FREQ_HZ, default=1.0, show_default=True)
@click.option("--wait-s", type=click.FloatRange(0, 3600), default=0.0, help="then wait this long (fish time)")
def heading_cmd(port: str, timeout_s: float, target_deg: float, freq_hz: float, wait_s: float) -> None:
    """Heading control to a target."""
    import math

    drive(port, timeout_s, lambda f: f.hold_heading(math.radians(target_deg), freq_hz), wait_s)


@cli.command("stop")
@port_options
def stop_cmd(port: str, timeout_s: float) -> None:
    """Stop swimming (IDLE)."""
    drive(port, timeout_s, lambda f: f.stop())


@cli.command("clear-fault")
@port_options
def clear_fault_cmd(port: str, timeout_s: float) -> None:
    """Clear a latched failsafe (the fish accepts it only once no fault is present any more)."""
    drive(port, timeout_s, lambda f: f.clear_fault())


@cli.command("status")
@port_options
def status_cmd(port: str, timeout_s: float) -> None:
    """Mode, frequency, heading, loads, battery and faults."""
    drive(port, timeout_s, lambda f: next(f.telemetry()))


@cli.command("params")
@port_options
@click.option("--set", "assignments", multiple=True, metavar="NAME=VALUE", help="set a parameter (repeatable)")
@click.option("--save", is_flag=True, help="save the parameters on the fish")
def params_cmd(port: str, timeout_s: float, assignments: tuple[str, ...], save: bool) -> None:
    """List the fish's parameters; set and save them."""
    with connect(port, timeout_s) as fish:
        try:
            for text in assignments:
                name, sep, value = text.partition("=")
                if not sep:
                    raise click.BadParameter(f"{text!r}: expected NAME=VALUE", param_hint="--set")
                try:
                    number = float(value)
                except ValueError:
                    raise click.BadParameter(f"{text!r}: {value!r} is not a number", param_hint="--set") from None
                fish.params.set(name.strip(), number)
            if save:
                fish.params.save()
            for name, p in fish.params.list().items():
                click.echo(f"{name:<16} {p['value']:>10g} {p['unit']:<8} [{p['min']:g}, {p['max']:g}] "
                           f"default {p['default']:g}")
        except client.FishError as exc:
            raise CliError(str(exc)) from None


@cli.command("telemetry")
@port_options
@click.option("--count", type=click.IntRange(1, 100000), default=10, show_default=True, help="frames to print")
def telemetry_cmd(port: str, timeout_s: float, count: int) -> None:
    """Print telemetry frames."""
    with connect(port, timeout_s) as fish:
        try:
            for k, msg in enumerate(fish.telemetry()):
                click.echo(json.dumps({"seq": msg.seq, **dict(msg.fields)}))
                if k + 1 >= count:
                    break
        except client.FishError as exc:
            raise CliError(str(exc)) from None
