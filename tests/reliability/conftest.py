"""Helpers of the bad-input tests: run a command in-process, and checksum a folder before and after."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture
def run_cli(monkeypatch, capsys):
    """`run_cli(entry_point, *args, name=None) -> (exit status, last line of stderr, all output)`, in-process.

    `entry_point` is a console entry point built with `lerobot_lvtg.utils.errors.command`, or any function run
    as the command `name` with `call_command`.
    """
    from lerobot_lvtg.utils.errors import call_command

    def run(entry_point, *args: str, name: str | None = None):
        capsys.readouterr()
        name = name or entry_point.command_name
        monkeypatch.setattr(sys, "argv", [name, *args])
        try:
            code = entry_point.run() if hasattr(entry_point, "run") else call_command(entry_point, name)
        except SystemExit as e:  # argparse, or an entry point that exits itself
            code = e.code
        out = capsys.readouterr()
        lines = [line for line in out.err.splitlines() if line.strip()]
        return code, (lines[-1] if lines else ""), out.out + out.err

    return run
