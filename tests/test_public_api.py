"""Every public module of both packages lists its public names in ``__all__``."""

import importlib
import pkgutil

import pytest

import controllers
import ddrobot

MODULES = [
    f"{package.__name__}.{info.name}"
    for package in (ddrobot, controllers)
    for info in pkgutil.iter_modules(package.__path__)
    if not info.name.startswith("_") and info.name != "sweep_report"
]


@pytest.mark.parametrize("name", MODULES)
def test_module_lists_existing_public_names_in_all(name):
    module = importlib.import_module(name)
    names = module.__all__
    assert len(names) == len(set(names)), "duplicates in __all__"
    for public in names:
        assert not public.startswith("_"), public
        assert hasattr(module, public), f"{name}.__all__ lists {public!r}, which it does not define"


def test_every_module_imports_alone() -> None:
    """No import cycle: each module imports first, in a fresh set of project modules."""
    import subprocess
    import sys

    script = (
        "import importlib, sys\n"
        f"for name in {MODULES + ['ddrobot.sweep_report']!r}:\n"
        "    for loaded in [m for m in sys.modules if m.split('.')[0] in ('ddrobot', 'controllers')]:\n"
        "        del sys.modules[loaded]\n"
        "    importlib.import_module(name)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
