"""The `crankfish` command line, one module per command group, thin over the SDK, hil_sim and protocol.

Every error a user can cause (a bad argument, a bad frame, a missing tool) ends in one line on stderr,
`crankfish: error: ...`, and exit status 2 (usage) or 1 (failure); never a traceback.
"""

from __future__ import annotations

import os
import subprocess

import click

from host_sdk.cli import (  # noqa: F401
    bench_cmd,
    console_cmd,
    demo_cmd,
    drive_cmds,
    flash_cmd,
    key_cmds,
    log_cmds,
    model_cmds,
    protocol_cmds,
    sim_cmds,
)
from host_sdk.cli.base import CliError, cli
from host_sdk.errors import FishError

__all__ = ["CliError", "cli", "main"]


def main(argv: list[str] | None = None) -> int:
    """Entry point: click, with every error reduced to one line; bare `crankfish` prints the help."""
    import sys

    if not (sys.argv[1:] if argv is None else argv):
        with click.Context(cli, info_name="crankfish") as ctx:
            click.echo(cli.get_help(ctx))
        return 0
    try:
        cli.main(args=argv, prog_name="crankfish", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.Abort:
        click.echo("crankfish: aborted", err=True)
        return 130
    except click.UsageError as exc:
        click.echo(f"crankfish: error: {exc.format_message()}", err=True)
        return 2
    except click.ClickException as exc:
        click.echo(f"crankfish: error: {exc.format_message()}", err=True)
        return 1
    except FishError as exc:  # a link lost where nobody caught it: the reason, one line, never "internal"
        click.echo(f"crankfish: error: {exc}", err=True)
        return 1
    except subprocess.TimeoutExpired as exc:
        click.echo(f"crankfish: error: {exc.cmd[0]} timed out after {exc.timeout} s", err=True)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a bug: one line, and the traceback on request
        if os.environ.get("CRANKFISH_DEBUG"):
            raise
        click.echo(
            f"crankfish: internal error: {type(exc).__name__}: {exc} (CRANKFISH_DEBUG=1 shows the traceback)", err=True
        )
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
