"""The package's layers: every import of a dvf_geo module points downwards.

See docs/architecture.md. Imports inside functions count like the others.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dvf_geo"
BASE = {"errors", "config", "atomic", "progress", "timing", "resolution", "dimensions",
        "parallel", "linalg"}

#: What each part of the package may import besides the base layer and itself.
ALLOWED = {
    "base": set(),
    "io": set(),
    "camera": set(),
    "matchers": set(),
    "pdal": {"io"},
    "simulate": {"io", "camera"},
    "engine": {"io", "camera"},
    "baselines": {"io", "engine"},
    "products": {"io"},
    "workflow": {"io", "camera", "matchers", "engine", "baselines", "products"},
    "cli": {"io", "pdal", "simulate", "workflow", "products"},
    "package": {"io"},
}


def _part(module: str) -> str:
    """The part of the package a dotted module name belongs to."""
    parts = module.split(".")
    if len(parts) == 1:
        return "package"
    if parts[1] in BASE:
        return "base"
    return parts[1]


def _is_module(name: str) -> bool:
    path = PACKAGE.parent / name.replace(".", "/")
    return path.is_dir() or path.with_suffix(".py").exists()


def _imports(path: Path) -> list[tuple[int, str]]:
    """The dvf_geo modules that the file imports, resolved, with their line numbers."""
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    name = ".".join(rel.parts)
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    pkg = pkg.removesuffix(".__init__")
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] == "dvf_geo":
                # "from . import x" may name a submodule: count it as one
                subs = [f"{mod}.{a.name}" for a in node.names if _is_module(f"{mod}.{a.name}")]
                out.extend((node.lineno, m) for m in (subs or [mod]))
        elif isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names if a.name.startswith("dvf_geo"))
    return out


FILES = sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_downwards(path):
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    own = _part(".".join(rel.parts).removesuffix(".__init__"))
    bad = [f"line {line}: {mod}" for line, mod in _imports(path)
           if _part(mod) not in {"base", own, "package"} | ALLOWED[own]]
    assert not bad, f"{path.relative_to(PACKAGE)} imports upwards: {bad}"


def test_every_part_has_a_layer():
    parts = {_part(".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts)
                   .removesuffix(".__init__")) for p in FILES}
    assert parts <= set(ALLOWED), parts - set(ALLOWED)


def test_no_module_is_over_about_600_lines():
    long = [f"{p.relative_to(PACKAGE)}: {n}" for p in FILES
            if (n := len(p.read_text().splitlines())) > 620]
    assert not long, long
