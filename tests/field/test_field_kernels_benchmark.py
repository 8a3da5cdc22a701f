"""benchmarks/field_kernels.py times every query shape and finds both kernels agreeing."""

import importlib.util
import json
from pathlib import Path

import pytest

from neslam.field import fused

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "field_kernels.py"


@pytest.mark.skipif(fused.library() is None, reason="no C compiler here")
def test_field_kernels_benchmark_writes_agreeing_timings(tmp_path):
    spec = importlib.util.spec_from_file_location("field_kernels", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--rounds", "1", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert [r["case"] for r in rows] == [c[0] for c in mod.CASES]
    for r in rows:
        assert r["torch_ms"] > 0 and r["fused_ms"] > 0
        assert r["max_rel_diff"] < 1e-4, r
    assert (tmp_path / "results.md").read_text().count("\n| ") == len(rows) + 1
