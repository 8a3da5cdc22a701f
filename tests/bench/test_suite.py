"""The benchmark suite on a tiny config: tables, rows, failures as rows, bad config."""

import json

import numpy as np
import pytest
import yaml

from neslam.bench import load_bench_config, parse_config, run_suite, write_report
from neslam.bench.report import markdown_table
from neslam.bench.suite import PeakRSS, add_time_ratios
from neslam.errors import ConfigError, DataError

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_config(cache) -> dict:
    return {
        "cache": str(cache),
        "reference": "odometry",
        "rpe_delta": 5,
        "mesh_points": 5000,
        "datasets": [{"name": "tiny", "synth": {"frames": 12, "width": 160, "height": 120}},
                     {"name": "absent", "path": "/nonexistent/neslam/seq", "optional": True}],
        "methods": [
            {"name": "odometry", "type": "odometry"},
            {"name": "orb", "type": "orb"},
            {"name": "colmap", "type": "colmap", "options": {"subsample": 3}},
            {"name": "tsdf_gt", "type": "tsdf", "poses": "gt", "options": {"voxel_size": 0.04}},
            {"name": "tsdf_odometry", "type": "tsdf", "poses": "odometry",
             "options": {"voxel_size": 0.04}},
            {"name": "w/o ICP loss", "type": "neslam", "set": ["no_such_part.enabled=false"]},
        ],
    }


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    import pycolmap

    root = tmp_path_factory.mktemp("bench")
    cfg = parse_config(tiny_config(root / "cache"))
    # COLMAP failing mid-run must give a row, not sink the suite
    orig = pycolmap.incremental_mapping

    def broken(*a, **k):
        raise RuntimeError("simulated mapper crash")

    pycolmap.incremental_mapping = broken
    try:
        result = run_suite(cfg, root / "out", progress=False)
    finally:
        pycolmap.incremental_mapping = orig
    paths = write_report(result, root / "out")
    return result, paths


def _row(result, dataset, method):
    return next(r for r in result["rows"] if r["dataset"] == dataset and r["method"] == method)


def test_rows_and_files(bench_run):
    result, paths = bench_run
    methods = [r["method"] for r in result["rows"] if r["dataset"] == "tiny"]
    assert methods == ["odometry", "orb", "colmap", "tsdf_gt", "tsdf_odometry", "w/o ICP loss"]
    data = json.loads(paths["json"].read_text())
    assert len(data["rows"]) == len(result["rows"])
    md = paths["md"].read_text()
    for m in methods:
        assert f"| {m} |" in md
    for p in paths["plots"]:
        assert p.stat().st_size > 1000
    assert {p.name for p in paths["plots"]} >= {"tiny_trajectories.png", "tiny_ate.png",
                                                "ate_bars.png"}


def test_tracking_rows_scored(bench_run):
    result, _ = bench_run
    odo = _row(result, "tiny", "odometry")
    assert odo["status"] == "ok"
    assert 0 < odo["ate_rmse_cm"] < 3.0
    assert odo["ate_mean_cm"] <= odo["ate_rmse_cm"] + 1e-9
    assert odo["frames_lost"] == 0
    assert odo["time_ratio"] == pytest.approx(1.0)
    assert odo["peak_rss_mb"] > 50
    orb = _row(result, "tiny", "orb")
    assert orb["status"] == "ok" and orb["time_ratio"] > 0
    s = result["series"]["tiny/orb"]
    assert len(s["ate_err_cm"]) == 12
    # the stored series reproduces the table's RMSE
    assert np.sqrt(np.mean(np.square(s["ate_err_cm"]))) == pytest.approx(orb["ate_rmse_cm"],
                                                                          rel=1e-6)


def test_failures_are_rows(bench_run):
    result, paths = bench_run
    col = _row(result, "tiny", "colmap")
    assert col["status"].startswith("failed:") and "simulated mapper crash" in col["status"]
    assert col["registration_rate"] == 0.0
    abl = _row(result, "tiny", "w/o ICP loss")
    assert abl["status"].startswith("not available")
    absent = _row(result, "absent", "*")
    assert absent["status"].startswith("skipped")
    md = paths["md"].read_text()
    assert "simulated mapper crash" in md and "not available" in md


def test_tsdf_rows_have_mesh_metrics(bench_run):
    result, _ = bench_run
    gt = _row(result, "tiny", "tsdf_gt")
    assert gt["status"] == "ok", gt["status"]
    assert 0 < gt["acc_cm"] < 8 and 0 < gt["comp_cm"] < 8 and gt["comp_ratio"] > 50
    odo = _row(result, "tiny", "tsdf_odometry")
    # odometry is sub-cm here, so its map, anchored in the GT world, is nearly the GT-pose one
    assert odo["status"] == "ok"
    assert abs(odo["acc_cm"] - gt["acc_cm"]) < 2.0
    assert abs(odo["comp_ratio"] - gt["comp_ratio"]) < 10.0


def test_single_seed_layout_unchanged(bench_run):
    result, paths = bench_run
    out = paths["md"].parent
    assert (out / "runs" / "tiny" / "odometry" / "trajectory.txt").is_file()
    assert not list((out / "runs" / "tiny" / "odometry").glob("seed*"))
    assert {r.get("seed") for r in result["rows"] if r["dataset"] == "tiny"} == {0}
    assert "summary" not in json.loads(paths["json"].read_text())
    md = paths["md"].read_text()
    assert "Mean ± std" not in md and "| seed |" not in md
    assert "seeds" not in result["meta"] and "tiny/odometry" in result["series"]


def test_time_ratio_against_reference():
    rows = [{"method": "a", "s_per_frame": 2.0}, {"method": "ref", "s_per_frame": 0.5},
            {"method": "c", "status": "failed"}]
    add_time_ratios(rows, "ref")
    assert rows[0]["time_ratio"] == 4.0 and rows[1]["time_ratio"] == 1.0
    assert "time_ratio" not in rows[2]


def test_peak_rss_sees_an_allocation():
    import gc

    # Garbage left by earlier tests, freed mid-block, would hide the allocation from RSS.
    gc.collect()
    with PeakRSS() as mem:
        x = np.ones(60 * 2**20 // 8)  # 60 MB, touched
        x.sum()
    del x
    assert mem.peak - mem.start > 40


@pytest.mark.parametrize("edit,field", [
    (lambda c: c["methods"][0].update(type="slam9000"), "methods[0].type"),
    (lambda c: c["datasets"][0].update(resolution=[320]), "datasets[0].resolution"),
    (lambda c: c["methods"][4].update(poses="nobody"), "methods[4].poses"),
    (lambda c: c.update(colour="blue"), "bench.colour"),
    (lambda c: c["methods"].append({"name": "orb", "type": "orb"}), "methods"),
    (lambda c: c["methods"][0].update(system="nice-slam"), "methods[0].system"),  # not neslam
    (lambda c: c["methods"].append({"name": "x", "type": "neslam", "system": "orb-slam"}),
     "methods[6].system"),
])
def test_bad_config_names_field(edit, field, tmp_path):
    c = tiny_config(tmp_path)
    edit(c)
    with pytest.raises(ConfigError) as e:
        parse_config(c)
    assert e.value.field == field


def test_bad_method_option_raises_before_writing(tmp_path):
    c = tiny_config(tmp_path / "cache")
    c["methods"][1]["options"] = {"ratio": 2.0}
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match="orb.ratio"):
        run_suite(parse_config(c), out, progress=False)
    c["methods"][1]["options"] = {"n_featurez": 10}
    with pytest.raises(ConfigError, match=r"methods\[1\]\.options\.n_featurez"):
        run_suite(parse_config(c), out, progress=False)
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_missing_dataset_raises_before_writing(tmp_path):
    c = tiny_config(tmp_path / "cache")
    c["datasets"][1]["optional"] = False
    out = tmp_path / "out"
    with pytest.raises(DataError, match="absent"):
        run_suite(parse_config(c), out, progress=False)
    assert not out.exists() and not (tmp_path / "cache").exists()


def test_yaml_errors_name_the_file(tmp_path):
    p = tmp_path / "bench.yaml"
    p.write_text("datasets: [\n  {name: x\n")
    with pytest.raises(DataError, match="bench.yaml"):
        load_bench_config(p)


def test_shipped_config_parses():
    from neslam.resources import config_path

    cfg = load_bench_config(config_path("bench.yaml"))
    names = [m.name for m in cfg.methods]
    assert {"orb", "odometry", "colmap", "tsdf_gt", "neslam"} <= set(names)
    assert {"synth_room", "synth_room_heavy", "tum_fr1_rpy"} == {d.name for d in cfg.datasets}
    yaml.safe_dump(tiny_config(".") )  # the test config itself is plain YAML


def test_markdown_table_dashes_missing():
    md = markdown_table([{"method": "m", "status": "ok", "ate_rmse_cm": 1.234}])
    assert "| m | 1.23 | – |" in md


def test_merge_results_later_run_wins():
    from neslam.bench.report import merge_results

    a = {"rows": [{"dataset": "d1", "method": "m", "status": "ok", "ate_rmse_cm": 1.0},
                  {"dataset": "d2", "method": "m", "status": "ok"}],
         "series": {"d1/m": {"t": [0]}}, "meta": {"wall_s": 1.0, "started": "a"}}
    b = {"rows": [{"dataset": "d1", "method": "m", "status": "ok", "ate_rmse_cm": 2.0},
                  {"dataset": "d1", "method": "n", "status": "ok"}],
         "series": {}, "meta": {"wall_s": 2.0, "started": "b"}}
    m = merge_results([a, b])
    assert [(r["dataset"], r["method"]) for r in m["rows"]] == [("d1", "m"), ("d1", "n"),
                                                                 ("d2", "m")]
    assert m["rows"][0]["ate_rmse_cm"] == 2.0
    assert m["meta"]["wall_s"] == 3.0 and "d1/m" in m["series"]


def test_status_warns_on_untracked_and_unregistered_rows():
    from neslam.bench.report import status_text

    assert status_text({"status": "ok"}) == "ok"
    s = status_text({"status": "ok", "nothing_tracked": True, "static_ate_cm": 4.4})
    assert "not tracked" in s and "4.40" in s
    s = status_text({"status": "ok", "registration_rate": 0.03, "registered": 3,
                     "submitted": 100})
    assert "3/100" in s and "not comparable" in s
    assert "not comparable" not in status_text({"status": "ok", "registration_rate": 0.96})
