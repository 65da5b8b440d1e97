"""What every command group shares: the root group, the one-line error, option helpers, the connection to a
fish, the status line, and writing files (an unwritable path is a one-line error)."""

from __future__ import annotations

import contextlib
import functools
import math
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import click

from host_sdk import client
from protocol import units


class Finite(click.FloatRange):
    """A float option within a range; NaN and infinities are refused by name (click's own range lets NaN
    through: every comparison with it is false)."""

    name = "finite float"

    def convert(self, value, param, ctx):
        number = click.FLOAT.convert(value, param, ctx) if not isinstance(value, float) else value
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return super().convert(number, param, ctx)


# the spec's limits as the options' ranges (one definition: protocol/fishlink.json "limits"); the fish's own
# FREQ_MAX (its parameter, what its servos can turn) is checked by the SDK against the fish itself
class FreqHz(Finite):
    """A tail-beat frequency: the help and the errors name the fish's FREQ_MAX, what it takes (1 Hz by default),
    not only the protocol's ceiling, which no fish of ours reaches."""

    def _describe_range(self) -> str:
        return f"0<x<=FREQ_MAX (the fish's parameter: 1 Hz by default, {self.max:g} Hz at most)"


FREQ_HZ = FreqHz(units.LIMITS["freq_hz"]["min"], units.LIMITS["freq_hz"]["max"], min_open=True)
_THETA2_DEG = math.degrees(units.LIMITS["theta2_rad"]["max"])
THETA2_DEG = Finite(-round(_THETA2_DEG, 3), round(_THETA2_DEG, 3))

FAULT_HELP = "SIM parameter, e.g. SIM_DXL_DROP=0.1 (repeatable; see `crankfish sim params`)"
PORT_HELP = "fish URL: /dev/ttyACM0, socket://host:port, rfc2217://..., or sim:// (a simulated fish)"


class CliError(click.ClickException):
    """A failure with a one-line explanation."""


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="crankfish")
def cli() -> None:
    """crankfish: firmware, host SDK and SIL simulator for a 2-DoF crank-slider robotic fish."""


def write_file(path: str | Path, text: str) -> None:
    try:
        Path(path).write_text(text)
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror or exc}") from None


def fault_params(faults: tuple[str, ...]):
    """SimParams with the --fault assignments (a bad one is a usage error naming it)."""
    from hil_sim.params import SimParams

    params = SimParams()
    try:
        params.update(faults)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--fault") from None
    return params


@contextlib.contextmanager
def interrupted() -> Iterator[threading.Event]:
    """An event that SIGINT or SIGTERM sets while the block runs (the previous handlers back afterwards): a
    command that holds a fish or runs a campaign stops cleanly instead of dying mid-step."""
    done = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: done.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield done
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def until_signal(check: Callable[[], str | None], period_s: float = 0.2) -> None:
    """Block until SIGINT or SIGTERM; `check()` is asked every period and returns a reason to stop (raised as
    a CliError) or None."""
    with interrupted() as done:
        while not done.wait(period_s):
            why = check()
            if why is not None:
                raise CliError(why)


KEY_HELP = "signing key file (crankfish key generate); also $CRANKFISH_KEY"
_SIGNING = "crankfish.signing"


def signing_options(f):
    """--key (or $CRANKFISH_KEY), --link-id and --allow-unsigned: kept for connect() in the click context, so
    the command itself does not take them."""

    @functools.wraps(f)
    def wrapper(*args, key: str | None, link_id: int, allow_unsigned: bool, **kwargs):
        click.get_current_context().meta[_SIGNING] = (key, link_id, allow_unsigned)
        return f(*args, **kwargs)

    wrapper = click.option("--allow-unsigned", is_flag=True,
                           help="with --key: talk to a fish that does not sign (to install a key on it)")(wrapper)
    wrapper = click.option("--link-id", type=click.IntRange(1, 255), default=1, show_default=True,
                           help="this host's signing link id (one per laptop or tool)")(wrapper)
    return click.option("--key", envvar="CRANKFISH_KEY", type=click.Path(dir_okay=False), help=KEY_HELP)(wrapper)


def port_options(f):
    f = signing_options(f)
    f = click.option("--timeout-s", type=Finite(0.1, 600), default=5.0, show_default=True,
                     help="how long to wait for the fish")(f)
    return click.option("--port", required=True, help=PORT_HELP)(f)


def connect(port: str, timeout_s: float, key: str | bytes | None = None, allow_unsigned: bool | None = None,
            link_id: int | None = None, reconnect: bool = False) -> client.Fish:
    """The fish at --port, signing as --key / --link-id say (the keyword arguments override them); `reconnect`:
    a lost link is opened again (commands that stay attached: the console, swim/turn/heading)."""
    ctx_key, ctx_link_id, ctx_allow = click.get_current_context().meta.get(_SIGNING, (None, 1, False))
    key = key if key is not None else ctx_key
    allow = ctx_allow if allow_unsigned is None else allow_unsigned
    link_id = ctx_link_id if link_id is None else link_id
    try:
        secret = client.load_key(key) if key is not None else None
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--key") from None
    try:
        return client.connect(port, timeout_s=timeout_s, key=secret, link_id=link_id, allow_unsigned=allow,
                              reconnect=reconnect)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--port") from None
    except client.FishError as exc:
        raise CliError(str(exc)) from None


FOXGLOVE_HELP = "serve a live Foxglove view on [HOST:]PORT (ws://; layout: host_sdk/foxglove_layout.json)"


def foxglove_option(f):
    return click.option("--foxglove", metavar="[HOST:]PORT", help=FOXGLOVE_HELP)(f)


def start_foxglove(address: str | None):
    """The live Foxglove server for --foxglove (None without it); a bad address is a usage error."""
    if address is None:
        return None
    from host_sdk.live import FoxgloveLive

    try:
        live = FoxgloveLive.start(address)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--foxglove") from None
    except OSError as exc:
        raise CliError(str(exc)) from None
    click.echo(f"Foxglove: open {live.url} (Open connection > Foxglove WebSocket; layout "
               "host_sdk/foxglove_layout.json)", err=True)
    return live


def table(head: tuple[str, ...], rows: list[tuple[str, ...]], aligns: str) -> list[str]:
    """Rows of text cells as aligned lines under a heading; `aligns` is one of < > per column."""
    widths = [max(len(r[k]) for r in [head, *rows]) for k in range(len(head))]

    def line(row: tuple[str, ...]) -> str:
        return "  ".join(f"{cell:{a}{w}}" for cell, a, w in zip(row, aligns, widths, strict=True)).rstrip()

    return [line(head)] + [line(r) for r in rows]


def status_line(fish: client.Fish) -> str:
    """One line of the fish's state as measured: mode, commanded -> achieved frequency, heading (and the target
    in heading mode) and theta2 in degrees, battery, faults, link quality."""
    t = fish.last_telemetry
    if t is None:
        return "no telemetry yet"
    mode = t.enum_name("mode")
    parts = [f"{mode:<10}", f"{t.si('freq_mhz'):.2f} -> {t.si('freq_meas_mhz'):.2f} Hz",
             f"heading {math.degrees(t.si('heading_mrad')):+6.1f} deg"]
    if mode == "HEADING" and fish.heading_samples:
        parts[-1] += f" (target {math.degrees(fish.heading_samples[-1].si('target_mrad')):+6.1f})"
    parts += [f"theta2 {math.degrees(t.si('theta2_mrad')):+6.1f} deg",
              f"loads {_percent(t.si('load1_permille')):3d}/{_percent(t.si('load2_permille')):3d} %",
              f"battery {t.si('voltage_mv'):5.2f} V"]
    faults = t.enum_flags("fault_flags")
    parts.append("faults " + (",".join(faults) if faults else "none"))
    q = fish.link_quality()
    heard = f"{100 * q['received_share']:.0f} %" + (f" ({q['lost']} lost, {q['crc_errors']} bad)"
                                                     if q["lost"] or q["crc_errors"] else "")
    # the share is of the fish's frames heard here; LINK_LOSS is the fish not hearing its host: both are the link
    parts.append(f"link LOST (the fish's LINK_LOSS; {heard} of its frames heard here)" if "LINK_LOSS" in faults
                 else f"link {heard}")
    return "  ".join(parts)


def _percent(fraction: float) -> int:
    """A share as a whole percent (an int: a load of -0.001 is 0 %, never "-0 %")."""
    return int(round(100 * fraction))


def print_status(fish: client.Fish) -> None:
    click.echo(status_line(fish))
