"""Every public function and class documents its parameters, and documents no parameter it
does not take (in the manner of python-control's docstring and keyword-argument tests).

For every name in a module's ``__all__`` that is a function or class defined in that module:
it has a docstring; every parameter of its signature (a class: its ``__init__``, a dataclass
its fields; and its public methods), apart from ``self``, ``cls``, ``*args`` and ``**kwargs``,
is listed in a numpy-style "Parameters" section or, in a short docstring without one, named
in the text; and every name listed under "Parameters" is a parameter of the signature (unless
the function takes ``**kwargs``). The fields of a dataclass may instead be listed under
"Attributes". The package tlw.export is checked by its own tests.
"""

import dataclasses
import importlib
import inspect
import pkgutil
import re
import sys
import types

import pytest

import tlw
import tlw.design
import tlw.identify
import tlw.plant
import tlw.report

PACKAGES = (tlw, tlw.plant, tlw.identify, tlw.design, tlw.report)
MODULES = sorted(f"{pkg.__name__}.{m.name}" for pkg in PACKAGES
                 for m in pkgutil.iter_modules(pkg.__path__) if not m.ispkg)

#: (module, name) of public functions whose parameters are still to be documented, with the
#: parameters concerned. app/export_job.py belongs to the export work and is documented there.
TO_DOCUMENT: dict = {}

_HEADER_UNDERLINE = re.compile(r"^\s*-{3,}\s*$")
_ENTRY = re.compile(r"^\*{0,2}[A-Za-z_]\w*(\s*,\s*\*{0,2}[A-Za-z_]\w*)*$")


def section_entries(doc, titles):
    """Names listed in the numpy-style sections `titles` of `doc`, or None without such a section.

    A section starts at a line holding its title, underlined with dashes, and ends at the next
    underlined title. Its entries are the lines at the title's indentation, ``name : type``,
    ``name1, name2 : type`` or a bare ``name``; lines indented further continue an entry (they
    may hold colons of their own). Any other line at the entry indentation is returned as
    written, so that a malformed entry is reported as a name the function does not take.
    """
    lines = doc.expandtabs().splitlines()
    names, found, base = [], False, None
    for i, line in enumerate(lines):
        is_header = i + 1 < len(lines) and _HEADER_UNDERLINE.match(lines[i + 1]) and line.strip()
        if is_header:
            base = len(line) - len(line.lstrip()) if line.strip() in titles else None
            found = found or base is not None
            continue
        if base is None or _HEADER_UNDERLINE.match(line) or not line.strip():
            continue
        if len(line) - len(line.lstrip()) > base:
            continue                                         # continuation of an entry
        head = line.strip().split(" : ", 1)[0].split(":", 1)[0].strip()
        if _ENTRY.match(head):
            names.extend(n.strip().lstrip("*") for n in head.split(","))
        else:
            names.append(line.strip())
    return names if found else None


def documented_objects(module_name):
    """(label, function, docstrings, is_dataclass) for every public callable of a module."""
    module = importlib.import_module(module_name)
    out = []
    for name in getattr(module, "__all__", ()):
        obj = getattr(module, name, None)
        if getattr(obj, "__module__", None) != module_name:
            continue                                         # a re-export, checked at home
        if inspect.isfunction(obj):
            out.append((name, obj, [inspect.getdoc(obj)], False))
        elif inspect.isclass(obj):
            init = vars(obj).get("__init__")
            class_doc = inspect.getdoc(obj) if obj.__doc__ else None
            if inspect.isfunction(init):
                out.append((name, init, [class_doc, init.__doc__ and inspect.getdoc(init)],
                            dataclasses.is_dataclass(obj)))
            elif not class_doc:
                out.append((name, None, [None], False))
            for method_name, member in vars(obj).items():
                if method_name.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if inspect.isfunction(member):
                    out.append((f"{name}.{method_name}", member,
                                [inspect.getdoc(getattr(obj, method_name))], False))
    return out


def problems(module_name, to_document=None):
    """One line per defect of the module's public callables, skipping ``to_document``'s."""
    to_document = TO_DOCUMENT if to_document is None else to_document
    found = []
    for label, function, docs, is_dataclass in documented_objects(module_name):
        docs = [d for d in docs if d and d.strip()]
        signature = inspect.signature(function) if function is not None else None
        params = [] if signature is None else [
            p.name for p in signature.parameters.values()
            if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
        if not docs:
            if function is None or "." not in label or params:
                found.append(f"{label}: no docstring")
            continue
        if function is None:
            continue
        allowed = to_document.get((module_name, label), set())
        sections = [section_entries(d, ("Parameters", "Other Parameters")) for d in docs]
        listed = {n for s in sections if s for n in s}
        if is_dataclass:
            listed |= {n for d in docs for n in (section_entries(d, ("Attributes",)) or ())}
        has_section = any(s is not None for s in sections) or (is_dataclass and listed)
        text = "\n".join(docs)
        undocumented = [
            p for p in params if p not in listed and p not in allowed
            and (has_section or not re.search(rf"\b{re.escape(p)}\b", text))]
        if undocumented:
            found.append(f"{label}: undocumented parameter(s) {undocumented}")
        takes_kwargs = any(p.kind == p.VAR_KEYWORD for p in signature.parameters.values())
        accepted = set(signature.parameters)
        extra = [n for s in sections if s for n in s if n not in accepted]
        if extra and not takes_kwargs:
            found.append(f"{label}: documents parameter(s) it does not take {extra}")
    return found


@pytest.mark.parametrize("module_name", MODULES)
def test_parameters_documented(module_name):
    assert problems(module_name) == []


def test_allow_list_is_current():
    """Every parameter still waiting for documentation exists and is still undocumented."""
    for (module_name, label), names in TO_DOCUMENT.items():
        entry = [o for o in documented_objects(module_name) if o[0] == label]
        assert entry, f"{module_name}.{label} is not a public callable"
        assert names <= set(inspect.signature(entry[0][1]).parameters), (module_name, label)
        found = [p for p in problems(module_name, to_document={})
                 if p.startswith(f"{label}: undocumented")]
        still = {n for n in names if found and repr(n) in found[0]}
        assert still == names, f"{module_name}.{label}: remove {sorted(names - still)} from TO_DOCUMENT"


def test_section_parser():
    doc = ("Summary.\n\nParameters\n----------\nx, y : float\n    Position [m]: see ``z``.\n"
           "    more: text\nmode: str\n*args : tuple\nNot a name here\n\n"
           "Returns\n-------\nfloat\n    Nothing: counted.\n")
    assert section_entries(doc, ("Parameters",)) == ["x", "y", "mode", "args", "Not a name here"]
    assert section_entries("Summary only, with ``x``.", ("Parameters",)) is None


def test_checker_finds_defects(monkeypatch):
    """The checker reports an undocumented parameter, a documented one the function does not
    take, and a missing docstring; a complete docstring passes."""
    probe = types.ModuleType("tlw_meta_probe")

    def good(x, *, rate_Hz=1.0, **kwargs):
        """Summary.

        Parameters
        ----------
        x : float
            Position [m]: any value.
        rate_Hz : float
            Rate [Hz].
        """

    def missing(x, y):
        """Uses ``x`` only."""

    def extra(x):
        """Summary.

        Parameters
        ----------
        x, gone : float
            Position [m].
        """

    def bare(x):
        pass

    @dataclasses.dataclass
    class Fields:
        """A record.

        Attributes
        ----------
        a_m : float
            Length [m].
        """

        a_m: float
        b_s: float

    for obj in (good, missing, extra, bare, Fields):
        obj.__module__ = probe.__name__
        setattr(probe, obj.__name__, obj)
    probe.__all__ = ["good", "missing", "extra", "bare", "Fields"]
    monkeypatch.setitem(sys.modules, probe.__name__, probe)
    assert problems(probe.__name__, to_document={}) == [
        "missing: undocumented parameter(s) ['y']",
        "extra: documents parameter(s) it does not take ['gone']",
        "bare: no docstring",
        "Fields: undocumented parameter(s) ['b_s']",
    ]
