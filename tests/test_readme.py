"""The README's two set-up commands, as a new user runs them: a fresh clone, a fresh virtual environment,
the first command exactly as written (install + `crankfish demo`); the second is the one `.ci/run` runs."""

from __future__ import annotations

import os
import re
import shutil
import subprocess

import pytest

from .helpers import ROOT


def _setup_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set-up: two commands", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line.strip() for line in block.splitlines() if line.strip() and not line.strip().startswith("#")]


def test_the_readme_has_two_commands_and_ci_runs_the_second():
    commands = _setup_commands()
    assert len(commands) == 2, commands
    assert commands[0].startswith("python3 -m venv .venv && ") and commands[0].endswith("crankfish demo")
    ci = (ROOT / ".ci" / "run").read_text()
    assert f"\n{commands[1]} " in ci or f"\n{commands[1]}\n" in ci, "the README's test command is not what CI runs"


@pytest.mark.timeout(600)  # a fresh virtual environment's install: 100-120 s here, more on a busy machine
def test_the_first_readme_command_works_in_a_fresh_clone(tmp_path):
    clone = tmp_path / "crankfish"
    if (ROOT / ".git").exists():
        subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(ROOT), str(clone)], check=True, timeout=120)
    else:  # an unpacked source tree: copy what a clone would hold
        shutil.copytree(ROOT, clone, ignore=shutil.ignore_patterns(".venv", "build", "*.egg-info", "__pycache__",
                                                                    "crankfish-demo", ".pytest_cache"))
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if "/.venv/" not in p + "/")
    proc = subprocess.run(["bash", "-c", _setup_commands()[0]], cwd=clone, env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rows = [line for line in proc.stdout.splitlines() if line.rstrip().endswith(("yes", "NO"))]
    assert len(rows) >= 12 and all(line.rstrip().endswith("yes") for line in rows), proc.stdout
    out = clone / "crankfish-demo"
    assert (out / "trajectory.png").stat().st_size > 10_000 and (out / "logs" / "heading.mcap").exists()
