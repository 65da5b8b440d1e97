"""crankfish console: an operator console that holds the link (MAVProxy's model): a live status line at the
bottom, commands typed at a prompt with history, the fish's STATUS_TEXT printed as it arrives.

One thread owns the Fish (heartbeats, telemetry, the commands in the order typed); the prompt runs in the main
thread (prompt_toolkit; plain lines when stdin is not a terminal, for scripts). Ctrl-C stops the fish and keeps
the console; Ctrl-D or `quit` stops it and exits; `detach` exits and leaves it swimming.
"""

from __future__ import annotations

import math
import os
import queue
import shlex
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import click

from host_sdk import client
from host_sdk.cli.base import THETA2_DEG, cli, connect, foxglove_option, port_options, start_foxglove, status_line
from host_sdk.cli.drive_cmds import params_table

HELP = """commands (angles in degrees, frequencies in Hz):
  swim F               symmetric mode at F Hz
  turn DEG [F]         asymmetric mode, motor 2 held at DEG (default 1 Hz)
  heading DEG [F]      heading control to DEG (CCW from x; default 1 Hz)
  stop                 stop swimming (also Ctrl-C)
  clear                clear a latched failsafe
  param NAME [VALUE]   read or set a parameter
  params               list the parameters
  save                 save the parameters on the fish
  status               the status line, once
  help                 this text
  quit                 stop the fish and leave (also Ctrl-D); `detach` leaves it swimming"""
POLL_S = 0.1


class ConsoleError(Exception):
    """A command typed wrong: said in one line, the console goes on."""


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConsoleError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ConsoleError(f"{what}: {text!r} is not a finite number")
    return value


def parse(line: str) -> tuple[str, Callable[[client.Fish], str]] | None:
    """A typed line as (verb, action on the fish returning what to print); None for an empty line.
    ConsoleError for a line that is not a command."""
    try:
        words = shlex.split(line)
    except ValueError as exc:
        raise ConsoleError(str(exc)) from None
    if not words:
        return None
    verb, args = words[0].lower(), words[1:]

    def arity(low: int, high: int) -> None:
        if not low <= len(args) <= high:
            usage = next((h.strip() for h in HELP.splitlines() if h.strip().startswith(verb + " ")
                          or h.strip() == verb), verb)
            raise ConsoleError(f"usage: {usage.split('  ')[0]}")

    if verb == "swim":
        arity(1, 1)
        f = _number(args[0], "frequency")
        return verb, lambda fish: (fish.swim(f), f"swimming at {f:g} Hz")[1]
    if verb == "turn":
        arity(1, 2)
        deg = _number(args[0], "theta2")
        if abs(deg) > THETA2_DEG.max:  # said in the degrees it was typed in (the SDK's error is in radians)
            raise ConsoleError(f"theta2: {deg:g} deg is beyond +-{THETA2_DEG.max:g} deg")
        f = _number(args[1], "frequency") if len(args) > 1 else 1.0
        return verb, lambda fish: (fish.turn(math.radians(deg), f), f"turning, theta2 {deg:g} deg at {f:g} Hz")[1]
    if verb == "heading":
        arity(1, 2)
        deg = _number(args[0], "heading")
        f = _number(args[1], "frequency") if len(args) > 1 else 1.0
        return verb, lambda fish: (fish.hold_heading(math.radians(deg), f),
                                   f"holding heading {deg:g} deg at {f:g} Hz")[1]
    if verb == "stop":
        arity(0, 0)
        return verb, lambda fish: (fish.stop(), "stopped")[1]
    if verb in ("clear", "clear-fault"):
        arity(0, 0)
        return verb, lambda fish: (fish.clear_fault(), "fault cleared")[1]
    if verb == "param":
        arity(1, 2)
        name = args[0]
        if len(args) == 1:
            return verb, lambda fish: f"{name} = {fish.params.get(name):g}"
        value = _number(args[1], name)
        return verb, lambda fish: f"{name} = {fish.params.set(name, value):g}"
    if verb == "params":
        arity(0, 0)
        return verb, lambda fish: "\n".join(params_table(fish.params.list()))
    if verb == "save":
        arity(0, 0)
        return verb, lambda fish: (fish.params.save(), "parameters saved on the fish")[1]
    if verb == "status":
        arity(0, 0)
        return verb, status_line
    if verb in ("help", "?"):
        return verb, lambda fish: HELP
    raise ConsoleError(f"unknown command {verb!r} (help lists them)")


class FishWorker:
    """The thread that owns the Fish: runs queued commands in order, keeps the link alive, keeps `status`
    current, and hands every line to print to `echo` (thread-safe under prompt_toolkit's patch_stdout)."""

    def __init__(self, fish: client.Fish, echo: Callable[[str], None]):
        self.fish = fish
        self.echo = echo
        self.status = status_line(fish)
        self.jobs: queue.Queue = queue.Queue()
        self.error: str | None = None
        self._stop = threading.Event()
        self._texts = len(fish.status_texts)
        self._thread = threading.Thread(target=self._run, name="console-fish", daemon=True)
        self._thread.start()

    def submit(self, verb: str, action: Callable[[client.Fish], str]) -> threading.Event:
        done = threading.Event()
        self.jobs.put((verb, action, done))
        return done

    def _run(self) -> None:
        fish = self.fish
        try:
            while not self._stop.is_set():
                try:
                    verb, action, done = self.jobs.get(timeout=0.0)
                except queue.Empty:
                    fish.wait(POLL_S)
                else:
                    try:
                        self.echo(action(fish))
                    except client.CommandRejectedError as exc:
                        self.echo(f"refused: {exc}")
                    except (client.FishError, ValueError) as exc:
                        self.echo(f"error: {exc}")
                    finally:
                        done.set()
                self._texts_out()
                self.status = status_line(fish)
        except Exception as exc:  # noqa: BLE001 - the link failed: said once, the console ends
            self.error = f"{type(exc).__name__}: {exc}"
            self.echo(f"link lost: {exc}")

    def _texts_out(self) -> None:
        texts = self.fish.status_texts
        for text in texts[self._texts:]:
            self.echo(f"fish: {text}")
        self._texts = len(texts)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def _run_line(worker: FishWorker, line: str, echo: Callable[[str], None]) -> bool:
    """Handle one typed line; False when the console should end."""
    word = line.strip().lower()
    if word in ("quit", "exit"):
        return False
    try:
        parsed = parse(line)
    except ConsoleError as exc:
        echo(f"error: {exc}")
        return True
    if parsed is not None:
        worker.submit(*parsed).wait(timeout=worker.fish.timeout_s * 4)
    return True


def _stop_fish(worker: FishWorker) -> None:
    worker.submit("stop", lambda fish: (fish.stop(), "stopped")[1]).wait(timeout=worker.fish.timeout_s * 2)


def _prompt_loop(worker: FishWorker, history_file: str | None) -> str:
    """The interactive prompt; returns how it ended: 'quit' or 'detach'."""
    from prompt_toolkit import PromptSession
    from prompt_toolkit.history import FileHistory, InMemoryHistory
    from prompt_toolkit.patch_stdout import patch_stdout

    history = InMemoryHistory()
    if history_file:
        try:
            Path(history_file).parent.mkdir(parents=True, exist_ok=True)
            history = FileHistory(history_file)
        except OSError:
            pass
    session: PromptSession = PromptSession(history=history, bottom_toolbar=lambda: " " + worker.status,
                                           refresh_interval=0.5)
    with patch_stdout(raw=True):
        while worker.error is None:
            try:
                line = session.prompt("fish> ")
            except KeyboardInterrupt:  # Ctrl-C: stop the fish, stay here
                print("Ctrl-C: stopping the fish")
                _stop_fish(worker)
                continue
            except EOFError:
                return "quit"
            if line.strip().lower() == "detach":
                return "detach"
            try:
                if not _run_line(worker, line, print):
                    return "quit"
            except KeyboardInterrupt:  # Ctrl-C while a command was under way
                print("Ctrl-C: stopping the fish")
                _stop_fish(worker)
    return "quit"


def _plain_loop(worker: FishWorker) -> str:
    """Lines from a pipe (no terminal): each command, then its answer."""
    for line in sys.stdin:
        if worker.error is not None:
            break
        if line.strip().lower() == "detach":
            return "detach"
        if not _run_line(worker, line, click.echo):
            return "quit"
    return "quit"


def _realtime(port: str) -> str:
    """A console drives a fish in real time: sim:// without realtime= becomes sim://?realtime=1."""
    if not port.startswith("sim://") or "realtime=" in port:
        return port
    return port + ("&" if "?" in port else "?") + "realtime=1"


@cli.command("console")
@port_options
@foxglove_option
@click.option("--history-file", type=click.Path(dir_okay=False),
              default=lambda: os.path.join(os.path.expanduser("~"), ".crankfish_history"),
              show_default="~/.crankfish_history", help="where the typed commands are kept")
def console_cmd(port: str, timeout_s: float, foxglove: str | None, history_file: str) -> None:
    """An operator console on the fish at --port: live status line, commands at a prompt (type `help`), the
    fish's messages as they arrive. Ctrl-C stops the fish; Ctrl-D or `quit` stops it and exits."""
    live = start_foxglove(foxglove)
    try:
        with connect(_realtime(port), timeout_s, reconnect=True) as fish:
            if live is not None:
                live.attach(fish)
            interactive = sys.stdin.isatty() and sys.stdout.isatty()
            echo = print if interactive else click.echo
            fish.on_link(lambda event, detail: echo(f"link lost: {detail}; reconnecting" if event == "lost"
                                                    else f"link back: {detail}"))
            worker = FishWorker(fish, echo)
            click.echo(f"connected to {port}: {worker.status}")
            click.echo("type help for the commands; Ctrl-C stops the fish, Ctrl-D leaves")
            try:
                how = _prompt_loop(worker, history_file) if interactive else _plain_loop(worker)
                if worker.error is None and how == "quit":
                    _stop_fish(worker)
            finally:
                worker.close()
            if how == "detach":
                click.echo("detached: the fish keeps swimming until its link-loss failsafe stops it (FS_LINK_MS)")
            else:
                click.echo(f"left the console: {status_line(fish)}")
            if worker.error is not None:
                raise click.ClickException(f"the link failed: {worker.error}")
    finally:
        if live is not None:
            live.close()
