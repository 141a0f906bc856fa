"""The package's layering: library modules import no config or entry-point code (Hydra,
OmegaConf, argparse, ``pinn_jax.cli``, the launchers), and no import circle exists."""

import ast
import os
import re

import tomllib

import pinn_jax

PKG = os.path.dirname(pinn_jax.__file__)
LAUNCHERS = {"pinn_jax.train", "pinn_jax.mpc.__main__", "pinn_jax.evaluate.__main__",
             "pinn_jax.scenarios.__main__", "pinn_jax.tune.__main__", "pinn_jax.export.__main__",
             "pinn_jax.simulate", "pinn_jax.plant_server", "pinn_jax.serve", "pinn_jax.history"}
FORBIDDEN_IN_LIBRARY = ("hydra", "omegaconf", "argparse")


def _modules() -> dict[str, str]:
    out = {}
    for root, _, files in os.walk(PKG):
        for f in files:
            if f.endswith(".py"):
                rel = os.path.relpath(os.path.join(root, f), os.path.dirname(PKG))
                name = rel[:-3].replace(os.sep, ".")
                out[name.removesuffix(".__init__")] = os.path.join(root, f)
    return out


def _imports(path: str, name: str, modules: dict[str, str]) -> set[str]:
    """Every module imported anywhere in the file (function bodies included)."""
    tree = ast.parse(open(path).read())
    pkg = name if path.endswith("__init__.py") else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            for a in node.names:
                full = f"{base}.{a.name}"
                found.add(full if full in modules else base)
    return found


def _graph():
    modules = _modules()
    return modules, {m: {i for i in _imports(p, m, modules) if i in modules and i != m}
                     for m, p in modules.items()}


def _is_library(m: str) -> bool:
    return not (m == "pinn_jax.cli" or m.startswith("pinn_jax.cli.") or m in LAUNCHERS)


def test_library_modules_import_no_config_or_cli_code():
    modules, graph = _graph()
    bad = []
    for m, path in modules.items():
        if not _is_library(m):
            continue
        for i in _imports(path, m, modules):
            top = i.split(".")[0]
            if top in FORBIDDEN_IN_LIBRARY or (i in modules and not _is_library(i)):
                bad.append(f"{m} imports {i}")
    assert not bad, bad
    assert "pinn_jax.cli.config" in modules and "pinn_jax.cli.setup" in modules


def test_no_import_circles():
    _, graph = _graph()
    # the package root only re-exports: edges into it would close trivial circles
    graph = {m: {i for i in deps if i != "pinn_jax"} for m, deps in graph.items()}
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(m, stack):
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle.extend(stack[stack.index(n):] + [m, n] if n in stack else [m, n])
                return True
            if state.get(n) is None and visit(n, stack + [m]):
                return True
        state[m] = 2
        return False

    for m in sorted(graph):
        if state.get(m) is None and visit(m, []):
            break
    assert not cycle, " -> ".join(cycle)
    assert not any("pinn_jax" in deps for m, deps in _graph()[1].items() if m != "pinn_jax"), \
        "a submodule imports the package root"


def test_one_array_alias():
    hits = []
    for m, path in _modules().items():
        if m != "pinn_jax._types" and re.search(r"^Array\s*=", open(path).read(), re.M):
            hits.append(m)
    assert not hits, hits


def test_package_data_covers_every_config_and_shipped_model():
    with open(os.path.join(os.path.dirname(PKG), "pyproject.toml"), "rb") as fh:
        globs = tomllib.load(fh)["tool"]["setuptools"]["package-data"]["pinn_jax"]
    import glob

    covered = {os.path.normpath(p) for g in globs for p in glob.glob(os.path.join(PKG, g))}
    every = {os.path.normpath(os.path.join(r, f)) for r, _, fs in os.walk(os.path.join(PKG, "conf"))
             for f in fs if f.endswith(".yaml")}
    assert every and every == {p for p in covered if p.startswith(os.path.join(PKG, "conf"))}
    models = os.path.join(PKG, "models")
    needed = {os.path.join(models, d, f) for d in os.listdir(models)
              if os.path.isdir(os.path.join(models, d)) for f in ("model.json", "params.msgpack")}
    assert len(needed) == 12 and needed <= covered  # cstr, electrochem, fourtank, column, cascade8, cascade20
