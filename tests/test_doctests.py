"""Docstring examples are executed code, in every package (run through the installed package,
tlw.*)."""

import doctest
import importlib
import pkgutil

import pytest

import tlw
import tlw.design
import tlw.export
import tlw.identify
import tlw.plant
import tlw.report

PACKAGES = (tlw, tlw.plant, tlw.identify, tlw.design, tlw.export, tlw.report)
MODULES = sorted(f"{pkg.__name__}.{m.name}" for pkg in PACKAGES
                 for m in pkgutil.iter_modules(pkg.__path__) if not m.ispkg)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0
