"""crankfish flash: the firmware and a board config onto a MicroPython board, with mpremote."""

from __future__ import annotations

from pathlib import Path

import click

from host_sdk.cli.base import CliError, cli


@cli.command("flash")
@click.option("--port", required=True, help="the board's serial port (as mpremote takes it)")
@click.option("--config", "config_path", required=True, type=click.Path(exists=True, dir_okay=False),
              help="board config JSON (see firmware_py/boards/)")
@click.option("--mpy", is_flag=True, help="compile with mpy-cross first")
@click.option("--march", type=click.Choice(["x64", "armv6m", "armv7m", "armv7emsp", "armv7emdp", "xtensawin"]),
              help="target architecture for native (viper) code in .mpy files")
@click.option("--resume", is_flag=True, help="no soft reset on connect (needed for the unix port)")
@click.option("--no-reset", is_flag=True, help="do not reset the board afterwards")
@click.option("--key", "key_path", type=click.Path(dir_okay=False),
              help="signing key file to put on the board (:crankfish.key): the fish then takes only signed frames")
def flash_cmd(port: str, config_path: str, mpy: bool, march: str | None, resume: bool, no_reset: bool,
              key_path: str | None) -> None:
    """Copy the firmware and a board config to a MicroPython board with mpremote, then reset it."""
    from host_sdk.client import load_key
    from host_sdk.flash import FlashError, flash

    try:
        key = load_key(key_path) if key_path else None
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--key") from None
    try:
        for line in flash(port, Path(config_path), mpy, march, resume, not no_reset, key=key):
            click.echo(line)
    except FlashError as exc:
        raise CliError(str(exc)) from None
