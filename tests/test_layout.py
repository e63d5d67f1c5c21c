"""services/ that a newcomer can find their way in (issue 20): size limits and docstrings.

No module over about 400 lines, no class over about 300, no function over about 60, each
module and each public function and class with a docstring of its job; the packages import
one way.  What is over a limit today is listed in ``OVER`` with
its size as a ceiling: it may shrink, never grow, and leaves the list once it fits (the test
says so), so the list only gets shorter.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.in_process

ROOT = Path(__file__).resolve().parents[1]
LIMITS = {"module": 400, "class": 300, "function": 60}
# What is over its limit now, with its size as the ceiling (lines, docstrings included):
# nothing since 2026-12-22 (the coordinator and the run manager were split by job).
OVER: dict[str, int] = {}


def _sizes() -> dict[str, tuple[str, int]]:
    """Every module, class and function of services/ with its kind and length in lines."""
    out: dict[str, tuple[str, int]] = {}
    for path in sorted((ROOT / "services").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        text = path.read_text(encoding="utf-8")
        out[rel] = ("module", len(text.splitlines()))
        tree = ast.parse(text)

        def visit(node: ast.AST, prefix: str, rel: str = rel) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    name = f"{prefix}{child.name}"
                    kind = "class" if isinstance(child, ast.ClassDef) else "function"
                    assert child.end_lineno is not None
                    out[f"{rel}::{name}"] = (kind, child.end_lineno - child.lineno + 1)
                    visit(child, f"{name}.")

        visit(tree, "")
    return out


def test_nothing_in_services_grows_past_the_size_limits() -> None:
    sizes = _sizes()
    over = {k: n for k, (kind, n) in sizes.items() if n > LIMITS[kind]}
    new = {k: n for k, n in over.items() if k not in OVER}
    assert not new, f"over the limits {LIMITS}: {new}; split them"
    grown = {k: (n, OVER[k]) for k, n in over.items() if n > OVER[k]}
    assert not grown, f"grew past their ceiling (now, ceiling): {grown}"
    fits = sorted(k for k in OVER if k not in over)
    assert not fits, f"now within the limits: remove {fits} from OVER"


def test_every_services_module_says_what_it_is_for() -> None:
    missing = []
    undocumented = []  # public functions and classes, nested ones too
    for path in sorted((ROOT / "services").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        rel = path.relative_to(ROOT).as_posix()
        if not ast.get_docstring(tree):
            missing.append(rel)
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                if not node.name.startswith("_") and not ast.get_docstring(node):
                    undocumented.append(f"{rel}::{node.name}")
    assert not missing, f"modules without a docstring: {missing}"
    assert not undocumented, f"public functions and classes without a docstring: {undocumented}"


# What each services package may import of the others (every package may import itself,
# agents, envs and services.logs): the runtime and the jobs know nothing of the control
# plane, the control plane nothing of the command line.
MAY_IMPORT = {
    "runtime": set(),
    "jobs": set(),
    "control": {"runtime", "jobs"},
    "cli": {"runtime", "jobs", "control"},
}


def _services_imports(path: Path) -> set[str]:
    """The services packages a module imports (``services.X...`` -> ``X``), lazy imports too."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        out |= {n.split(".")[1] for n in names if n.startswith("services.")}
    return out


def test_services_packages_import_one_way() -> None:
    assert set(MAY_IMPORT) | {"logs", "api"} >= {
        p.stem if p.is_file() else p.name
        for p in (ROOT / "services").iterdir()
        if p.name != "__init__.py" and not p.name.startswith("__")
    }, "a new module or package under services/: give it a place in MAY_IMPORT"
    wrong = {}
    for pkg, allowed in MAY_IMPORT.items():
        for path in sorted((ROOT / "services" / pkg).rglob("*.py")):
            bad = _services_imports(path) - allowed - {pkg, "logs"}
            if bad:
                wrong[path.relative_to(ROOT).as_posix()] = sorted(bad)
    assert not wrong, f"imports against the layering {MAY_IMPORT}: {wrong}"


def test_the_documented_entry_points_resolve() -> None:
    # services.api.create_app (issue 20: kept as documented) and `swarm` = services.cli:main.
    import tomllib

    from services import api
    from services.cli import main
    from services.control import app

    assert api.create_app is app.create_app
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["swarm"] == "services.cli:main" and callable(main)
