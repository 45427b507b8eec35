"""The package's layers: every import points down (or sideways within a layer), and no
module reaches into another module's private names.

Imports are read with :mod:`ast` from the source of every module under
``src/v2xplatoon``, function-local and ``TYPE_CHECKING`` imports included: a lazy
import of a higher layer is still a back-arrow.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "v2xplatoon"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("stats", "io", "seeds"),
    ("sim", "memory"),
    ("control",),
    ("fhddpg",),
    ("analysis",),
    ("scenarios",),
    ("driving",),
    ("runs", "provenance"),
    ("experiments",),
    ("envs", "api"),
    ("cli", "docs_config", "__init__"),
)
"""Top-level units of ``v2xplatoon`` bottom-up: a unit imports only units of its own or a
lower layer. ``__init__`` is the package itself (it registers the Gymnasium envs)."""

BACK_ARROW_EXCEPTIONS: frozenset[tuple[str, str]] = frozenset()
"""``(importing module, imported module)`` pairs allowed to point up; none today."""


def _module_name(path: Path) -> str:
    parts = ("v2xplatoon",) + path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str) -> bool:
    rel = Path(*name.split(".")[1:])
    return (PACKAGE / rel).with_suffix(".py").exists() or (PACKAGE / rel / "__init__.py").exists()


def _unit(module: str) -> str:
    """The top-level unit of a ``v2xplatoon`` module: ``v2xplatoon.sim.ssdp`` -> ``sim``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _layer(unit: str) -> int:
    for i, units in enumerate(LAYERS):
        if unit in units:
            return i
    raise AssertionError(f"{unit}: not in LAYERS; add it to the layer it belongs to")


def _resolve(node: ast.ImportFrom, module: str, is_package: bool) -> str:
    """The absolute module name of a (possibly relative) ``from ... import``."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(path: Path) -> list[tuple[str, str | None, int]]:
    """``(imported module, imported name or None, line)`` of every ``v2xplatoon`` import."""
    module = _module_name(path)
    out: list[tuple[str, str | None, int]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names if a.name.startswith("v2xp")]
        elif isinstance(node, ast.ImportFrom):
            source = _resolve(node, module, path.name == "__init__.py")
            if source.split(".")[0] == "v2xplatoon":
                out += [(source, a.name, node.lineno) for a in node.names]
    return out


def _private_attributes(path: Path) -> list[tuple[str, int]]:
    """``module._name`` accesses on a name bound to an imported ``v2xplatoon`` module."""
    tree = ast.parse(path.read_text(), str(path))
    bound: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("v2xplatoon") and a.asname:
                    bound[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if node.module.startswith("v2xplatoon") and _is_module(full):
                    bound[a.asname or a.name] = full
    return [
        (f"{bound[n.value.id]}.{n.attr}", n.lineno)
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute)
        and isinstance(n.value, ast.Name)
        and n.value.id in bound
        and n.attr.startswith("_")
        and not n.attr.startswith("__")
    ]


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_unit_has_a_layer():
    units = {_unit(_module_name(p)) for p in SOURCES}
    for unit in units:
        _layer(unit)
    assert {"sim", "control", "analysis", "stats", "cli"} <= units


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    module = _module_name(path)
    mine = _layer(_unit(module))
    back = [
        f"line {line}: {source} (layer {_layer(_unit(source))} > {mine})"
        for source, _, line in _imports(path)
        if _layer(_unit(source)) > mine and (module, source) not in BACK_ARROW_EXCEPTIONS
    ]
    assert not back, f"{module} imports a higher layer: {back}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_private_names_of_other_modules(path):
    module = _module_name(path)
    found = [
        (f"{source}.{name}", line)
        for source, name, line in _imports(path)
        if name is not None and name.startswith("_") and not name.startswith("__")
    ] + _private_attributes(path)
    bad = [f"line {line}: {name}" for name, line in found if name.rpartition(".")[0] != module]
    assert not bad, f"{module} uses private names of other modules: {bad}"


def test_the_checks_catch_a_back_arrow_and_a_private_import(tmp_path, monkeypatch):
    fake = tmp_path / "v2xplatoon"
    (fake / "sim").mkdir(parents=True)
    (fake / "sim" / "__init__.py").write_text("")
    bad = fake / "sim" / "bad.py"
    bad.write_text(
        "from v2xplatoon.experiments.plots import _save\n"
        "from v2xplatoon.sim import ssdp\n"
        "def f():\n    import v2xplatoon.cli\n    return ssdp._columns\n"
    )
    (fake / "sim" / "ssdp.py").write_text("")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", fake)
    with pytest.raises(AssertionError, match="experiments.plots.*cli|cli.*experiments"):
        test_imports_point_down(bad)
    with pytest.raises(AssertionError, match=r"_save.*ssdp\._columns"):
        test_no_private_names_of_other_modules(bad)
