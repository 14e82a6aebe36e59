"""Shared test helpers."""

from __future__ import annotations

import subprocess
import sys

import pytest


def run_cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """Run ``ddrobot ARGS`` in a subprocess, as a user would."""
    return subprocess.run(
        [sys.executable, "-m", "ddrobot.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture
def cli():
    """The ``ddrobot`` command, run in a subprocess."""
    return run_cli
