"""scripts/benchmark: one table of sections serves the full run and ``--only``, and the
committed results/benchmark.md is what the package renders from results/benchmark.json."""

import json
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "results", "benchmark.json")


@pytest.fixture(scope="module")
def benchmark():
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    try:
        import benchmark
    finally:
        sys.path.remove(os.path.join(ROOT, "scripts"))
    return benchmark


def test_sections_table_is_the_full_run_and_the_only_choices(benchmark):
    with open(RESULTS) as fh:
        cases = json.load(fh)["cases"]
    for name, blocks in cases.items():
        written = set(blocks) - {"P", "updated"}
        assert written <= set(benchmark.SECTIONS), (name, written - set(benchmark.SECTIONS))
        assert set(blocks.get("updated", {})) <= set(benchmark.SECTIONS)
    ap = benchmark.parser()
    assert ap.parse_args(["--only", *benchmark.SECTIONS]).only == list(benchmark.SECTIONS)
    with pytest.raises(SystemExit):
        ap.parse_args(["--only", "no_such_section"])


def test_committed_markdown_is_rendered_from_the_json(benchmark):
    with open(RESULTS) as fh:
        results = json.load(fh)
    with open(os.path.join(ROOT, "results", "benchmark.md")) as fh:
        assert fh.read() == benchmark.markdown(results) + "\n"
