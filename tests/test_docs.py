"""The documentation: the results pages are up to date with the committed records, the
README stays short and its API example names only what the package has, the docs site's
pages and API pages exist, and (when mkdocs is installed) the site builds strictly."""

import ast
import importlib
import os
import re
import shutil
import subprocess
import sys

import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(ROOT, "README.md")
DOCS = os.path.join(ROOT, "docs")


def _example(path: str) -> str:
    text = open(path).read()
    found = re.search(r"```python\n(import jax\n.*?)```", text, re.S)
    assert found, f"{path}: no API example"
    return found.group(1)


@pytest.fixture(scope="module")
def docs_results():
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    try:
        import docs_results
    finally:
        sys.path.remove(os.path.join(ROOT, "scripts"))
    return docs_results


def test_results_pages_are_generated_from_the_records(docs_results):
    assert docs_results.stale() == [], "run: python scripts/docs_results"


def test_readme_is_short_and_keeps_its_api_example():
    lines = open(README).read().count("\n")
    assert lines <= 250, f"README.md has {lines} lines"
    assert _example(README) == _example(os.path.join(DOCS, "api", "index.md"))


def test_api_example_names_exist():
    """Every ``module.name`` the example uses on pinn_jax and its modules exists."""
    import pinn_jax as pj

    tree = ast.parse(_example(README))
    modules = {"pj": pj}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "pinn_jax":
            for a in node.names:
                modules[a.asname or a.name] = importlib.import_module(f"pinn_jax.{a.name}")
    missing = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in modules and not hasattr(modules[node.value.id], node.attr):
            missing.append(f"{node.value.id}.{node.attr}")
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute) \
                and isinstance(node.value.value, ast.Name) and node.value.value.id == "pj":
            sub = getattr(pj, node.value.attr, None)
            if sub is not None and not hasattr(sub, node.attr):
                missing.append(f"pj.{node.value.attr}.{node.attr}")
    assert not missing, missing


def _nav_pages(nav) -> list[str]:
    out = []
    for item in nav:
        if isinstance(item, str):
            out.append(item)
        elif isinstance(item, dict):
            for v in item.values():
                out += [v] if isinstance(v, str) else _nav_pages(v)
    return out


def test_site_pages_exist_and_api_pages_name_importable_modules():
    with open(os.path.join(ROOT, "mkdocs.yml")) as fh:
        cfg = yaml.safe_load(fh)
    pages = _nav_pages(cfg["nav"])
    assert [p for p in pages if not os.path.isfile(os.path.join(DOCS, p))] == []
    on_disk = {os.path.relpath(os.path.join(r, f), DOCS) for r, _, fs in os.walk(DOCS)
               for f in fs if f.endswith(".md")}
    assert on_disk - set(pages) == set(), "pages missing from mkdocs.yml's nav"
    for page in pages:
        for name in re.findall(r"^::: (\S+)", open(os.path.join(DOCS, page)).read(), re.M):
            importlib.import_module(name)


@pytest.mark.skipif(shutil.which("mkdocs") is None
                    and not os.path.exists(os.path.join(os.path.dirname(sys.executable), "mkdocs")),
                    reason="mkdocs not installed (make docs installs the docs extra)")
def test_site_builds_strictly(tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "mkdocs")
    p = subprocess.run([exe if os.path.exists(exe) else "mkdocs", "build", "--strict", "--quiet",
                        "--site-dir", str(tmp_path / "site")], cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
