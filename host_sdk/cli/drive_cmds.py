"""Driving a fish from the terminal: swim, turn, heading (attached: they hold the link and show a live status line
until Ctrl-C or --for, then stop the fish), stop, clear-fault, status, params, telemetry."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable

import click

from host_sdk import client
from host_sdk.cli.base import (
    FREQ_HZ,
    THETA2_DEG,
    CliError,
    Finite,
    cli,
    connect,
    foxglove_option,
    interrupted,
    port_options,
    print_status,
    start_foxglove,
    status_line,
    table,
)

REFRESH_S = 0.2  # the status line is redrawn this often (the fish's time)
LOG_EVERY_S = 1.0  # without a terminal, one status line a second


def attached_options(f):
    """--for, --detach and --foxglove, for the commands that set the fish swimming."""
    f = foxglove_option(f)
    f = click.option("--detach", is_flag=True,
                     help="send the command and exit, leaving the fish swimming (its link-loss failsafe stops it)")(f)
    return click.option("--for", "for_s", type=Finite(0, 86400), default=None,
                        help="stay attached this many seconds (the fish's time), then stop the fish; default: until "
                             "Ctrl-C")(f)


class StatusDisplay:
    """The live status line: redrawn in place on a terminal, one line a second otherwise; STATUS_TEXT messages
    from the fish printed above it as they come."""

    def __init__(self, fish: client.Fish):
        self.fish = fish
        self.tty = sys.stdout.isatty()
        self._texts = len(fish.status_texts)
        self._last_line_s: float | None = None
        self._drawn = False

    def update(self) -> None:
        new = self.fish.status_texts[self._texts:]
        self._texts = len(self.fish.status_texts)
        for text in new:
            self._clear()
            click.echo(f"fish: {text}")
        line = status_line(self.fish)
        if self.tty:
            click.echo("\r\x1b[2K" + line, nl=False)
            self._drawn = True
        else:
            now = self.fish.link.now_s()
            if self._last_line_s is None or now - self._last_line_s >= LOG_EVERY_S:
                click.echo(line)
                self._last_line_s = now

    def link_event(self, event: str, detail: str) -> None:
        """The link lost ("link lost: why, reconnecting") or back ("link back: the fish's state")."""
        self._clear()
        click.echo(f"link lost: {detail}; reconnecting" if event == "lost" else f"link back: {detail}")

    def _clear(self) -> None:
        if self.tty and self._drawn:
            click.echo("\r\x1b[2K", nl=False)
            self._drawn = False

    def done(self) -> None:
        if self.tty and self._drawn:
            click.echo("")
            self._drawn = False


def attached(port: str, timeout_s: float, action: Callable[[client.Fish], None], for_s: float | None, detach: bool,
             foxglove: str | None) -> None:
    """Connect, send the command, then hold the link (heartbeats go out) with a live status line until Ctrl-C,
    SIGTERM or `for_s` of the fish's time; then STOP, and the state after it. With `detach`, return at once."""
    live = start_foxglove(foxglove)
    try:
        with connect(port, timeout_s, reconnect=not detach) as fish:
            if live is not None:
                live.attach(fish)
            try:
                action(fish)
                fish.next_telemetry()  # the state after the command took effect
            except ValueError as exc:
                raise click.BadParameter(str(exc)) from None
            except client.FishError as exc:
                raise CliError(str(exc)) from None
            if detach:
                print_status(fish)
                click.echo("detached: the fish keeps swimming; with no host on the link its link-loss failsafe "
                           "stops it (FS_LINK_MS, 3 s by default); `crankfish stop` stops it at once", err=True)
                return
            _hold(fish, for_s, timeout_s)
    finally:
        if live is not None:
            live.close()


def _hold(fish: client.Fish, for_s: float | None, timeout_s: float) -> None:
    display = StatusDisplay(fish)
    fish.on_link(display.link_event)
    end = None if for_s is None else fish.link.now_s() + for_s
    why_stop = "Ctrl-C"
    with interrupted() as done:
        while not done.is_set():
            if end is not None and fish.link.now_s() >= end:
                why_stop = f"{for_s:g} s"
                break
            fish.wait(REFRESH_S)
            display.update()
            if fish.link.now_s() - (fish.last_telemetry_s or 0.0) > timeout_s:
                display.done()
                raise CliError(f"the fish went silent: no telemetry for {timeout_s:g} s (its link-loss failsafe "
                               "stops it)")
        display.done()
        try:
            fish.stop()
            fish.next_telemetry()
        except client.FishError as exc:
            raise CliError(f"after {why_stop}: stop: {exc}") from None
        click.echo(f"stopped after {why_stop}: " + status_line(fish))


@cli.command("swim")
@port_options
@click.option("--freq-hz", type=FREQ_HZ, required=True, help="tail-beat frequency (at most the fish's FREQ_MAX)")
@attached_options
def swim_cmd(port: str, timeout_s: float, freq_hz: float, for_s: float | None, detach: bool,
             foxglove: str | None) -> None:
    """Symmetric mode: swim straight, attached (live status line) until Ctrl-C or --for, then stop."""
    attached(port, timeout_s, lambda f: f.swim(freq_hz), for_s, detach, foxglove)


@cli.command("turn")
@port_options
@click.option("--theta2-deg", type=THETA2_DEG, required=True, help="motor-2 angle")
@click.option("--freq-hz", type=FREQ_HZ, default=1.0, show_default=True)
@attached_options
def turn_cmd(port: str, timeout_s: float, theta2_deg: float, freq_hz: float, for_s: float | None, detach: bool,
             foxglove: str | None) -> None:
    """Asymmetric mode: turn with motor 2 held at theta2, attached until Ctrl-C or --for, then stop."""
    attached(port, timeout_s, lambda f: f.turn(math.radians(theta2_deg), freq_hz), for_s,
             detach, foxglove)


@cli.command("heading")
@port_options
@click.option("--target-deg", type=Finite(-180, 180), required=True, help="heading (CCW from x, deg)")
@click.option("--freq-hz", type=FREQ_HZ, default=1.0, show_default=True)
@attached_options
def heading_cmd(port: str, timeout_s: float, target_deg: float, freq_hz: float, for_s: float | None, detach: bool,
                foxglove: str | None) -> None:
    """Heading control to a target, attached until Ctrl-C or --for, then stop."""
    attached(port, timeout_s, lambda f: f.hold_heading(math.radians(target_deg), freq_hz),
             for_s, detach, foxglove)


def one_shot(port: str, timeout_s: float, action: Callable[[client.Fish], object]) -> None:
    """Connect, do it, print the state after it took effect."""
    with connect(port, timeout_s) as fish:
        try:
            action(fish)
            fish.next_telemetry()
        except client.FishError as exc:
            raise CliError(str(exc)) from None
        print_status(fish)


@cli.command("stop")
@port_options
def stop_cmd(port: str, timeout_s: float) -> None:
    """Stop swimming (IDLE)."""
    one_shot(port, timeout_s, lambda f: f.stop())


@cli.command("clear-fault")
@port_options
def clear_fault_cmd(port: str, timeout_s: float) -> None:
    """Clear a latched failsafe (the fish accepts it only once no fault is present any more)."""
    one_shot(port, timeout_s, lambda f: f.clear_fault())


@cli.command("status")
@port_options
def status_cmd(port: str, timeout_s: float) -> None:
    """Mode, frequency, heading, loads, battery, faults and link quality, as the fish measures them now."""
    one_shot(port, timeout_s, lambda f: None)


def parse_assignment(text: str, hint: str = "--set") -> tuple[str, float]:
    """NAME=VALUE with a finite number; a usage error naming it otherwise."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise click.BadParameter(f"{text!r}: expected NAME=VALUE", param_hint=hint)
    try:
        number = float(value)
    except ValueError:
        raise click.BadParameter(f"{text!r}: {value!r} is not a number", param_hint=hint) from None
    if not math.isfinite(number):
        raise click.BadParameter(f"{text!r}: {value!r} is not a finite number", param_hint=hint)
    return name.strip(), number


def params_table(params: dict) -> list[str]:
    """The fish's parameter list as aligned rows: name, value, unit, range, default."""
    rows = [(name, f"{p['value']:g}", p["unit"] or "-", f"{p['min']:g} .. {p['max']:g}", f"{p['default']:g}")
            for name, p in params.items()]
    return table(("name", "value", "unit", "range", "default"), rows, "<><<>")


@cli.command("params")
@port_options
@click.option("--set", "assignments", multiple=True, metavar="NAME=VALUE", help="set a parameter (repeatable)")
@click.option("--save", is_flag=True, help="save the parameters on the fish (they survive a reboot)")
def params_cmd(port: str, timeout_s: float, assignments: tuple[str, ...], save: bool) -> None:
    """List the fish's parameters (after setting and saving them)."""
    parsed = [parse_assignment(text) for text in assignments]
    with connect(port, timeout_s) as fish:
        try:
            for name, number in parsed:
                stored = fish.params.set(name, number)
                click.echo(f"{name} = {stored:g}", err=True)
            if save:
                fish.params.save()
            table = fish.params.list()
        except client.FishError as exc:
            raise CliError(str(exc)) from None
        for line in params_table(table):
            click.echo(line)
        if save:
            click.echo(f"saved {len(table)} parameters on the fish", err=True)


@cli.command("telemetry")
@port_options
@click.option("--count", type=click.IntRange(1, 100000), default=10, show_default=True, help="frames to print")
def telemetry_cmd(port: str, timeout_s: float, count: int) -> None:
    """Print telemetry frames (JSON, one a line)."""
    with connect(port, timeout_s) as fish:
        try:
            for k, msg in enumerate(fish.telemetry()):
                click.echo(json.dumps({"seq": msg.seq, **dict(msg.fields)}))
                if k + 1 >= count:
                    break
        except client.FishError as exc:
            raise CliError(str(exc)) from None
