"""What a test needs of its machine: a tool, a privilege. Under CI (``CI`` set, as ``.ci/run`` sets
it) a missing one fails the test, since CI provides it; elsewhere the test skips, saying what is missing."""

from __future__ import annotations

import os
from typing import NoReturn

import pytest

IN_CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def unavailable(reason: str, *, module_level: bool = False) -> NoReturn:
    """Skip for ``reason`` (what is missing), or fail when CI is set.

    At module level (``module_level=True``) the failure is a collection error of that module.
    """
    if IN_CI:
        pytest.fail(f"{reason}; CI is set, so this test must run", pytrace=False)
    pytest.skip(reason, allow_module_level=module_level)
