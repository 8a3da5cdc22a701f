"""benchmarks/speed.py runs both modes end to end on a tiny room and reports every stage."""

import importlib.util
import json
import math
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "speed.py"


def test_speed_benchmark_reports_modes_stages_and_odometry_ratio(tiny_room, fast_overrides,
                                                                   tmp_path):
    spec = importlib.util.spec_from_file_location("speed", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sets = sum((["--set", s] for s in fast_overrides), [])
    rc = mod.main(["--data", str(tiny_room), "--resolution", "80x60", "--max-frames", "4",
                   "--seeds", "0", "--out", str(tmp_path), *sets,
                   "--set", "output.mesh=false", "--set", "output.n_renders=0"])
    assert rc == 0
    res = json.loads((tmp_path / "results.json").read_text())["results"][tiny_room.name]
    assert res["odometry_s_per_frame"] > 0
    assert set(res["modes"]) == {"sequential", "parallel"}
    for mode, r in res["modes"].items():
        (run,) = r["runs"]
        # timed from outside: start-up and finish are in it, so it exceeds the frame loop
        assert run["process_s_per_frame"] > run["loop_s_per_frame"] > 0, mode
        assert math.isclose(run["x_odometry"],
                            run["process_s_per_frame"] / res["odometry_s_per_frame"])
        stages = run["stages_s_per_frame"]
        for name in ("load", "prior", "tracking", "mapping", "finish", "start-up"):
            assert stages[name] > 0, (mode, name)
        assert math.isfinite(run["ate_rmse_cm"])
        assert 0.5 < run["loop_cores"] < 2.5, mode  # CPU time over wall time of the loop
    assert "wait_for_map" in res["modes"]["parallel"]["runs"][0]["stages_s_per_frame"]
    md = (tmp_path / "results.md").read_text()
    assert "| sequential |" in md and "| parallel |" in md and "start-up" in md
