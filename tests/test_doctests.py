"""Docstring examples are executed code (run through the installed package, tlw.*)."""

import doctest
import importlib
import pkgutil

import pytest

import tlw.identify
import tlw.plant

MODULES = sorted(f"{pkg.__name__}.{m.name}" for pkg in (tlw.plant, tlw.identify)
                 for m in pkgutil.iter_modules(pkg.__path__))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
