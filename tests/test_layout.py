"""The code's layout rules, checked on the source tree.

- Nobody outside a package reaches for its private names: ``_name`` defined in a module of
  ``pinn_jax`` is used only by that module, or, inside a subpackage (``pinn_jax/mpc/``), by the
  modules of that subpackage; a private submodule (``pinn_jax/mpc/_step.py``) is imported only
  from its own package.  Checked on every import and every attribute of an imported module in
  ``pinn_jax/``, ``scripts/``, ``examples/`` and ``tests/``.
- In ``pinn_jax/`` no module is over 500 lines and no function over 80 lines.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = ROOT / "pinn_jax"
SCANNED = ("pinn_jax", "scripts", "examples", "tests")
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _module_file(dotted: str) -> pathlib.Path | None:
    """The file of a ``pinn_jax`` module (``pinn_jax.mpc`` -> ``pinn_jax/mpc/__init__.py``)."""
    if dotted != "pinn_jax" and not dotted.startswith("pinn_jax."):
        return None
    base = ROOT.joinpath(*dotted.split("."))
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _home(path: pathlib.Path) -> pathlib.Path:
    """The unit inside which a module's private names may be shared: the module itself for
    a top-level module of ``pinn_jax``, its package directory inside a subpackage."""
    return path if path.parent == PKG else path.parent


def _allowed(importer: pathlib.Path, dotted: str, name: str) -> bool:
    """May ``importer`` use the private ``name`` of module ``dotted``?"""
    target = _module_file(dotted)
    if target is None:
        return True
    sub = _module_file(f"{dotted}.{name}")
    if sub is not None:  # a private submodule: only from its own package
        return importer.is_relative_to(sub.parent)
    home = _home(target)
    return importer == home if home.is_file() else importer.is_relative_to(home)


def _violations(path: pathlib.Path, source: str | None = None) -> list[str]:
    """The private names of other modules that the file ``path`` (or ``source`` read as that
    file) uses, as ``file:line: module.name``."""
    tree = ast.parse(path.read_text() if source is None else source, filename=str(path))
    bound: dict[str, str] = {}  # local name -> pinn_jax module it is bound to
    out: list[str] = []

    def check(dotted: str, name: str, line: int) -> None:
        if _private(name) and not _allowed(path, dotted, name):
            out.append(f"{path.relative_to(ROOT)}:{line}: {dotted}.{name}")

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                for i in range(1, len(parts)):
                    check(".".join(parts[:i]), parts[i], node.lineno)
                if _module_file(a.name) is not None:
                    bound[a.asname or parts[0]] = a.name if a.asname else parts[0]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            parts = node.module.split(".")
            for i in range(1, len(parts)):
                check(".".join(parts[:i]), parts[i], node.lineno)
            for a in node.names:
                check(node.module, a.name, node.lineno)
                if _module_file(f"{node.module}.{a.name}") is not None:
                    bound[a.asname or a.name] = f"{node.module}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            chain, base = [node.attr], node.value
            while isinstance(base, ast.Attribute):
                chain.append(base.attr)
                base = base.value
            if not (isinstance(base, ast.Name) and base.id in bound):
                continue
            dotted = bound[base.id]
            for attr in reversed(chain):
                check(dotted, attr, node.lineno)
                if _module_file(f"{dotted}.{attr}") is None:
                    break
                dotted = f"{dotted}.{attr}"
    return sorted(set(out))


def _sources(*dirs: str) -> list[pathlib.Path]:
    return sorted(p for d in dirs for p in (ROOT / d).rglob("*.py") if ".venv" not in p.parts)


def test_no_module_uses_another_modules_private_names():
    bad = [v for p in _sources(*SCANNED) for v in _violations(p)]
    assert not bad, "private names used outside their module or package:\n" + "\n".join(bad)


def test_the_private_name_check_sees_each_form():
    """The checker flags ``from m import _x``, ``m._x`` on an imported module and a private
    submodule imported from outside its package, and allows its own package's use."""
    probe = PKG / "closed_loop.py"
    source = ("from pinn_jax.reference import _params\nfrom pinn_jax import reference, mpc\n"
              "reference._consistent\nimport pinn_jax.mpc._step\nmpc.make_step\n")
    found = _violations(probe, source)
    assert any("pinn_jax.reference._params" in f for f in found)
    assert any("pinn_jax.reference._consistent" in f for f in found)
    if _module_file("pinn_jax.mpc._step") is not None:
        assert any("pinn_jax.mpc._step" in f for f in found)
        assert _allowed(PKG / "mpc" / "__init__.py", "pinn_jax.mpc", "_step")
    assert not any("make_step" in f for f in found)
    assert _allowed(PKG / "reference.py", "pinn_jax.reference", "_params")


@pytest.mark.parametrize("path", _sources("pinn_jax"), ids=lambda p: str(p.relative_to(PKG)))
def test_module_and_function_sizes(path):
    src = path.read_text()
    n = src.count("\n")
    assert n <= MAX_MODULE_LINES, f"{path.relative_to(ROOT)} has {n} lines"
    long = [f"{f.name} ({f.end_lineno - f.lineno + 1} lines, line {f.lineno})"
            for f in ast.walk(ast.parse(src))
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
            and f.end_lineno - f.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{path.relative_to(ROOT)}: functions over {MAX_FUNCTION_LINES} lines: {long}"
