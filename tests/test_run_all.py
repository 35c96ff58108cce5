"""benchmarks/run_all.py: RESULTS.md sections replaced per benchmark, the others kept."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_all():
    spec = importlib.util.spec_from_file_location("run_all", ROOT / "benchmarks" / "run_all.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_benchmark_is_found(run_all):
    names = run_all.benchmarks()
    assert {"bvm", "net", "runtime"} <= set(names)
    assert all(p.name == f"bench_{n}.py" for n, p in names.items())


def test_merge_replaces_fresh_sections_and_keeps_the_others(run_all):
    fake = Path("bench_net.py")
    old = run_all.merge("", {"net": run_all.section("net", fake, [], "| a |\n", _when()),
                             "bvm": "<!-- bench:bvm -->\nold bvm\n<!-- /bench:bvm -->\n"},
                        ["bvm", "net"])
    new = run_all.merge(old, {"net": run_all.section("net", fake, ["--seconds", "1"],
                                                     "| b |\n", _when())}, ["bvm", "net"])
    assert "old bvm" in new and "| b |" in new and "| a |" not in new
    assert new.index("bench:bvm") < new.index("bench:net")
    assert "`python benchmarks/bench_net.py --seconds 1`" in new
    assert new.startswith(run_all.HEAD) and new.count("<!-- bench:net -->") == 1


def test_the_committed_results_parse(run_all):
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    found = {m["name"] for m in run_all._SECTION.finditer(text)}
    assert found and found <= set(run_all.benchmarks())


def test_an_unknown_benchmark_is_refused(run_all, capsys):
    assert run_all.main(["--only", "nope", "--no-write"]) == 2
    assert "no benchmark named nope" in capsys.readouterr().err


def _when():
    import datetime as dt
    return dt.datetime(2026, 12, 21, 12, 0, tzinfo=dt.timezone.utc)
