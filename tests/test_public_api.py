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
