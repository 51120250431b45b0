"""Benchmark result files (issue 30): one file per benchmark, named by what it measures, each
measurement inside it stamped with the code version it measured."""
from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
_spec = importlib.util.spec_from_file_location("results_store", ROOT / "benchmarks" / "results_store.py")
store = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(store)


def test_a_measurement_is_appended_with_its_code_version(tmp_path):
    f = tmp_path / "bench.json"
    store.record(f, {"median_ms": 1.0}, "a thing")
    store.record(f, {"median_ms": 2.0}, "a thing")
    doc = json.loads(f.read_text())
    assert doc["what"] == "a thing" and [m["median_ms"] for m in doc["measurements"]] == [1.0, 2.0]
    assert all(m["code_version"] and m["recorded_utc"] for m in doc["measurements"])
    assert store.latest(f)["median_ms"] == 2.0


def test_a_file_of_the_old_one_measurement_shape_reads_as_one(tmp_path):
    f = tmp_path / "old.json"
    f.write_text(json.dumps({"median_ms": 3.0}))
    assert store.measurements(f) == [{"median_ms": 3.0}]
    store.record(f, {"median_ms": 4.0}, "a thing")
    assert [m["median_ms"] for m in store.measurements(f)] == [3.0, 4.0]


def test_the_committed_result_files_carry_their_history_inside_not_in_their_names():
    files = sorted(RESULTS.glob("*.json"))
    assert files
    for f in files:
        assert not re.search(r"_(s\d+|before|after|final\d*|rerun|inline\d*|wire\d+|\d+)\.json$", f.name), f.name
        doc = json.loads(f.read_text())
        assert doc.get("what") and doc["measurements"], f.name
        assert all(m.get("code_version") for m in doc["measurements"]), f.name
