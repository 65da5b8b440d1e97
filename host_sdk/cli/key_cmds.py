"""crankfish key: make a signing key, put it on a fish, change it, take it off (protocol/README.md 3.1)."""

from __future__ import annotations

import os
import secrets

import click

from host_sdk import client
from host_sdk.cli.base import CliError, Finite, cli, connect

KEY_FILE = click.Path(dir_okay=False)


@cli.group("key")
def key_group() -> None:
    """Signing keys: generate, install, remove."""


@key_group.command("generate")
@click.argument("path", type=KEY_FILE)
@click.option("--force", is_flag=True, help="replace an existing file")
def key_generate(path: str, force: bool) -> None:
    """Write 32 random bytes to PATH, readable by you alone (mode 0600)."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise CliError(f"{path} exists: --force replaces it (and locks out every fish that has that key)") from None
    except OSError as exc:
        raise CliError(f"cannot write {path}: {exc.strerror or exc}") from None
    with os.fdopen(fd, "wb") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(secrets.token_bytes(32))
    click.echo(f"wrote a new signing key to {path} (mode 0600)")


def _key(path: str, option: str) -> bytes:
    try:
        return client.load_key(path)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint=option) from None


@key_group.command("install")
@click.option("--port", required=True, help="fish URL (as for every --port)")
@click.option("--key", "key_path", required=True, type=KEY_FILE, help="the key to put on the fish")
@click.option("--old-key", type=KEY_FILE, help="the fish's current key, if it has one")
@click.option("--link-id", type=click.IntRange(1, 255), default=1, show_default=True)
@click.option("--timeout-s", type=Finite(0.1, 600), default=5.0, show_default=True)
def key_install(port: str, key_path: str, old_key: str | None, link_id: int, timeout_s: float) -> None:
    """Set the key of a fish that has none (it travels in clear: do it over the cable), or change it with a
    command signed by --old-key (the new key travels wrapped)."""
    new = _key(key_path, "--key")
    old = _key(old_key, "--old-key") if old_key else None
    with connect(port, timeout_s, key=old, allow_unsigned=old is None, link_id=link_id) as fish:
        try:
            fish.install_key(new)
        except client.FishError as exc:
            raise CliError(str(exc)) from None
    click.echo(f"the fish now takes only frames signed with {key_path}")


@key_group.command("remove")
@click.option("--port", required=True, help="fish URL (as for every --port)")
@click.option("--key", "key_path", required=True, type=KEY_FILE, envvar="CRANKFISH_KEY",
              help="the fish's key: removing it takes a signed command")
@click.option("--link-id", type=click.IntRange(1, 255), default=1, show_default=True)
@click.option("--timeout-s", type=Finite(0.1, 600), default=5.0, show_default=True)
def key_remove(port: str, key_path: str, link_id: int, timeout_s: float) -> None:
    """Take the key off a fish (a command signed with it): it then takes unsigned frames again."""
    with connect(port, timeout_s, key=_key(key_path, "--key"), allow_unsigned=False, link_id=link_id) as fish:
        try:
            fish.remove_key()
        except client.FishError as exc:
            raise CliError(str(exc)) from None
    click.echo("the fish's key is removed: it takes unsigned frames")
