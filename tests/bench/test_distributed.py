"""``neslam bench --workers N``: run planning, failed rows, and a 2-worker LocalCluster run."""

import json
import sys

import pytest
import yaml

from neslam.bench import parse_config
from neslam.bench.distributed import (
    assemble,
    failed_row,
    import_distributed,
    payload,
    plan_runs,
)
from neslam.errors import ConfigError

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# timing and memory: the fields that differ between two runs of the same row
UNSTABLE = {"time_total_s", "time_total_std_s", "s_per_frame", "track_s_per_frame",
            "track_s_per_frame_std", "time_ratio", "peak_rss_mb", "rss_increase_mb"}


def tiny_config(root) -> dict:
    broken = root / "not_a_dataset"  # a folder, so the config passes; opening it raises
    broken.mkdir(parents=True, exist_ok=True)
    return {
        "cache": str(root / "cache"),
        "reference": "odometry",
        "rpe_delta": 5,
        "mesh_points": 5000,
        "datasets": [{"name": "tiny", "synth": {"frames": 12, "width": 160, "height": 120}},
                     {"name": "broken", "path": str(broken)},
                     {"name": "absent", "path": str(root / "nowhere"), "optional": True}],
        "methods": [
            {"name": "odometry", "type": "odometry"},
            {"name": "orb", "type": "orb", "datasets": ["tiny"]},
            # fuses the odometry row's trajectory: a task that depends on another
            {"name": "tsdf_odometry", "type": "tsdf", "poses": "odometry",
             "options": {"voxel_size": 0.04}, "datasets": ["tiny"]},
        ],
    }


def _stable(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in UNSTABLE}


# --- pure logic, no Dask ----------------------------------------------------------------------
def test_plan_runs_order_deps_and_skips(tmp_path):
    from neslam.bench.suite import locate_datasets

    cfg = parse_config(tiny_config(tmp_path))
    runs, skipped = plan_runs(cfg, locate_datasets(cfg))
    assert [r.key for r in runs] == [("tiny", "odometry", 0), ("tiny", "orb", 0),
                                     ("tiny", "tsdf_odometry", 0), ("broken", "odometry", 0)]
    assert [r.deps for r in runs] == [(), (), ("odometry",), ()]
    assert runs[0].folder is None and runs[3].folder.endswith("not_a_dataset")
    assert [row["status"].split(":")[0] for _, row in skipped] == ["skipped"]
    # filters as the serial path's; a source filtered out leaves no dependency
    runs, _ = plan_runs(cfg, locate_datasets(cfg), only_datasets=["tiny"],
                        only_methods=["orb", "tsdf_odometry"])
    assert [(r.method.name, r.deps) for r in runs] == [("orb", ()), ("tsdf_odometry", ())]


def test_failed_row_and_assemble(tmp_path):
    from neslam.bench.suite import locate_datasets

    cfg = parse_config(tiny_config(tmp_path))
    runs, skipped = plan_runs(cfg, locate_datasets(cfg))
    try:
        raise ValueError("simulated crash")
    except ValueError as e:
        row = failed_row(runs[1], e)
    assert row["status"] == "failed: ValueError: simulated crash"
    assert row["dataset"] == "tiny" and row["method"] == "orb" and row["type"] == "orb"
    assert row["notes"] == [] and "simulated crash" in row["traceback"]
    assert "test_failed_row_and_assemble" in row["traceback"]

    # payloads arrive in completion order; rows come out in the serial order
    ok = {"method": "odometry", "status": "ok", "notes": [], "s_per_frame": 0.5}
    fused = {"method": "tsdf_odometry", "status": "ok", "notes": [], "s_per_frame": 1.0}
    payloads = {runs[3].key: payload(failed_row(runs[3], OSError("disk"))),
                runs[2].key: payload(fused),
                runs[1].key: payload(row),
                runs[0].key: payload(ok, {"t": [0.0]})}
    res = assemble(cfg, runs, skipped, payloads, t_start=0.0, extra_meta={"workers": 2})
    assert [(r["dataset"], r["method"]) for r in res["rows"]] == [
        ("tiny", "odometry"), ("tiny", "orb"), ("tiny", "tsdf_odometry"),
        ("broken", "odometry"), ("absent", "*")]
    assert res["rows"][2]["time_ratio"] == 2.0 and "time_ratio" not in res["rows"][1]
    assert res["rows"][3]["status"] == "failed: OSError: disk"
    assert list(res["series"]) == ["tiny/odometry"]
    assert res["meta"]["workers"] == 2 and res["meta"]["reference"] == "odometry"
    # a run that never reported is a failed row too, not a missing one
    del payloads[runs[2].key]
    res = assemble(cfg, runs, skipped, payloads, t_start=0.0)
    assert res["rows"][2]["status"].startswith("failed: RuntimeError")


def test_missing_dask_is_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import raises ImportError
    with pytest.raises(ConfigError, match=r"'--workers'.*'distributed' package") as e:
        import_distributed("--workers")
    assert "\n" not in str(e.value)


def test_negative_workers_rejected(tmp_path):
    from neslam.cli import main

    p = tmp_path / "bench.yaml"
    p.write_text(yaml.safe_dump(tiny_config(tmp_path)))
    assert main(["bench", "--config", str(p), "--out", str(tmp_path / "o"),
                 "--workers", "-1", "--quiet"]) == 2
    assert not (tmp_path / "o").exists()


# --- a LocalCluster of 2 workers ------------------------------------------------------------
def test_two_workers_match_serial(tmp_path):
    pytest.importorskip("distributed")
    from neslam.cli import main

    cfg_path = tmp_path / "bench.yaml"
    cfg_path.write_text(yaml.safe_dump(tiny_config(tmp_path)))
    # the workers generate the synthetic scene (under a lock) before the serial run reuses it
    dist, serial = tmp_path / "dist", tmp_path / "serial"
    assert main(["bench", "--config", str(cfg_path), "--out", str(dist), "--workers", "2",
                 "--quiet"]) == 0
    assert main(["bench", "--config", str(cfg_path), "--out", str(serial), "--datasets",
                 "tiny", "absent", "--quiet"]) == 0
    d = json.loads((dist / "results.json").read_text())
    s = json.loads((serial / "results.json").read_text())

    keys = [(r["dataset"], r["method"]) for r in d["rows"]]
    assert keys == [("tiny", "odometry"), ("tiny", "orb"), ("tiny", "tsdf_odometry"),
                    ("broken", "odometry"), ("absent", "*")]
    bad = d["rows"][3]
    assert bad["status"].startswith("failed: DataError:")
    assert "unknown dataset layout" in bad["status"] and "not_a_dataset" in bad["traceback"]
    assert "unknown dataset layout" in (dist / "results.md").read_text()

    good = [r for r in d["rows"] if r["dataset"] != "broken"]
    assert [(r["dataset"], r["method"]) for r in s["rows"]] == [(r["dataset"], r["method"])
                                                                for r in good]
    for rd, rs in zip(good, s["rows"]):
        assert _stable(rd) == _stable(rs), rd["method"]
    assert good[2]["status"] == "ok" and good[2]["acc_cm"] > 0  # fused odometry's track
    assert d["series"] == s["series"] and list(d["series"]) == ["tiny/odometry", "tiny/orb"]
    assert d["meta"]["workers"] == 2 and "workers" not in s["meta"]
    assert (dist / "runs" / "tiny" / "tsdf_odometry" / "mesh.ply").is_file()



def test_two_seeds_two_workers_match_serial(tmp_path):
    """``--seeds 0,1``: the same rows, series, summary and per-seed folders from the workers
    as serially."""
    pytest.importorskip("distributed")
    from neslam.cli import main

    c = tiny_config(tmp_path)
    c["datasets"] = c["datasets"][:1]
    c["methods"] = [c["methods"][0], c["methods"][2]]  # odometry, and TSDF fusion of its track
    cfg_path = tmp_path / "bench.yaml"
    cfg_path.write_text(yaml.safe_dump(c))
    dist, serial = tmp_path / "dist", tmp_path / "serial"
    for out, extra in ((dist, ["--workers", "2"]), (serial, [])):
        assert main(["bench", "--config", str(cfg_path), "--out", str(out), "--seeds", "0,1",
                     "--quiet", *extra]) == 0
    d = json.loads((dist / "results.json").read_text())
    s = json.loads((serial / "results.json").read_text())
    keys = [(r["method"], r["seed"]) for r in d["rows"]]
    assert keys == [("odometry", 0), ("tsdf_odometry", 0), ("odometry", 1), ("tsdf_odometry", 1)]
    assert keys == [(r["method"], r["seed"]) for r in s["rows"]]
    for rd, rs in zip(d["rows"], s["rows"]):
        assert rd["status"] == "ok", rd["status"]
        assert _stable(rd) == _stable(rs), (rd["method"], rd["seed"])
    assert d["series"] == s["series"] and len(d["series"]) == 2
    assert [_stable(e["metrics"]) for e in d["summary"]] == [_stable(e["metrics"])
                                                            for e in s["summary"]]
    assert d["meta"]["seeds"] == s["meta"]["seeds"] == [0, 1]
    for out in (dist, serial):
        for seed in (0, 1):
            assert (out / "runs" / "tiny" / "tsdf_odometry" / f"seed{seed}" / "mesh.ply").is_file()
