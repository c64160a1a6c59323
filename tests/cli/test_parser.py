"""Tests of :mod:`evjax.cli.parser`: the entry point, in-process and as the installed console script."""

import shutil
import subprocess
import sys

from evjax import cli
from evjax.maneuvers import list_maneuvers


def test_help_exits_0(capsys):
    assert cli.main(["--help"]) == 0
    assert "simulate" in capsys.readouterr().out


def test_console_script_maneuvers():
    exe = shutil.which("evjax")
    cmd = [exe, "maneuvers"] if exe else [sys.executable, "-m", "evjax", "maneuvers"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert {n for n, _ in list_maneuvers()} == {line.split()[0] for line in proc.stdout.splitlines()}
