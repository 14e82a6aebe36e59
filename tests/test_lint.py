"""The code base is ruff clean (the rules in pyproject.toml): lint runs with the tests."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from ci_tools import unavailable

ROOT = Path(__file__).resolve().parent.parent


def test_ruff_check_passes() -> None:
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    if ruff is None:
        unavailable("ruff is not installed (pip install -e '.[dev]')")
    done = subprocess.run([ruff, "check", "ddrobot", "controllers", "tests"], cwd=ROOT, capture_output=True,
                          text=True)  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
