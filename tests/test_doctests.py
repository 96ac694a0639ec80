"""The examples in the docstrings run: every ``>>>`` block of the core's and the domain's modules.

Modules are found by walking the packages; a module whose docstrings hold no example costs only
its import. An example that needs a slow fit or a simulator belongs in a test, not a docstring."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import affordance
import domains


def _modules_with_examples() -> list[str]:
    names = []
    for pkg in (affordance, domains):
        for info in pkgutil.walk_packages(pkg.__path__, prefix=pkg.__name__ + "."):
            spec = importlib.util.find_spec(info.name)
            origin = getattr(spec, "origin", None)
            if origin and origin.endswith(".py"):
                with open(origin, encoding="utf-8") as fh:
                    if ">>> " in fh.read():
                        names.append(info.name)
    names += [p.__name__ for p in (affordance,) if ">>> " in (p.__doc__ or "")]
    return sorted(set(names))


MODULES = _modules_with_examples()


def test_some_modules_have_examples():
    assert len(MODULES) >= 3, MODULES


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} failed (run python -m doctest -v on it)"
