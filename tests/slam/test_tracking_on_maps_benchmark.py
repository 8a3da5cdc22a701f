"""benchmarks/tracking_on_maps.py runs end to end on a tiny room and reports sane errors."""

import importlib.util
import json
import math
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "tracking_on_maps.py"


def test_tracking_on_maps_reports_every_variant_and_start(tiny_room, fast_overrides, tmp_path):
    spec = importlib.util.spec_from_file_location("tracking_on_maps", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sets = sum((["--set", s] for s in fast_overrides), [])
    rc = mod.main([str(tiny_room), "--resolution", "80x60", "--frames", "5", "--per-map", "1",
                   "--seeds", "0", "--out", str(tmp_path), *sets,
                   "--variant", "random=tracking.selector=random",
                   "--variant", "kp=tracking.selector=keypoints,tracking.n_keypoints=16,"
                                "tracking.min_keypoints=4"])
    assert rc == 0
    saved = json.loads((tmp_path / "results.json").read_text())
    res = saved["results"]
    assert set(res) == {"random / gt", "random / prior", "kp / gt", "kp / prior"}
    for key, s in res.items():
        assert s["n"] >= 2 and math.isfinite(s["cm"]) and math.isfinite(s["deg"])
        # one frame of motion: the tracked pose stays within a few cm / deg of GT
        assert s["cm"] < 5 and s["deg"] < 5, key
    assert res["random / gt"]["start_cm"] < 1e-3 < res["random / prior"]["start_cm"]
    assert "| kp / prior |" in (tmp_path / "results.md").read_text()
    # the rows behind each mean are kept, one per tracked frame and seed
    for key, rows in saved["rows"].items():
        assert len(rows) == res[key]["n"]
        assert all(1 <= r["frame"] < 7 and r["seed"] == 0 for r in rows)
        assert math.isclose(sum(r["cm"] for r in rows) / len(rows), res[key]["cm"])
