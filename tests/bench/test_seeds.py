"""``seeds`` / ``--seeds``: one run per seed, per-seed folders and ratios, mean ± std summary."""

import json

import numpy as np
import pytest
import yaml

from neslam.bench import load_bench_config, parse_config, run_suite, write_report
from neslam.bench.distributed import assemble, bench_seeds, payload, plan_runs
from neslam.bench.report import COLUMNS, results_markdown, summarize
from neslam.errors import ConfigError

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SEEDS = [3, 7]


def seeded_config(cache, seeds=SEEDS) -> dict:
    """The cheapest pair that needs a seed-matched dependency: odometry, and TSDF fusion of
    its track (whose mesh score samples points with the run's seed, so its numbers vary)."""
    return {
        "cache": str(cache), "reference": "odometry", "rpe_delta": 5, "mesh_points": 2000,
        "seeds": seeds,
        "datasets": [{"name": "tiny", "synth": {"frames": 12, "width": 160, "height": 120}}],
        "methods": [{"name": "odometry", "type": "odometry"},
                    {"name": "tsdf_odometry", "type": "tsdf", "poses": "odometry",
                     "options": {"voxel_size": 0.04}}],
    }


# --- config and CLI -------------------------------------------------------------------------
@pytest.mark.parametrize("seeds", [[], [0, 0], [-1], ["a"], [1.5], [True], 2, "0,1"])
def test_bad_seeds_name_the_field(seeds, tmp_path):
    with pytest.raises(ConfigError) as e:
        parse_config(seeded_config(tmp_path, seeds))
    assert e.value.field == "seeds"


def test_seeds_default_to_seed(tmp_path):
    c = seeded_config(tmp_path)
    del c["seeds"]
    c["seed"] = 5
    assert bench_seeds(parse_config(c)) == [5]
    assert bench_seeds(parse_config(seeded_config(tmp_path))) == SEEDS


@pytest.mark.parametrize("text", ["0,x", "0,,1", "", "1,1", "-2"])
def test_bad_seeds_flag_is_an_error(text, tmp_path, capsys):
    from neslam.cli import main

    p = tmp_path / "bench.yaml"
    p.write_text(yaml.safe_dump(seeded_config(tmp_path / "cache")))
    out = tmp_path / "o"
    assert main(["bench", "--config", str(p), "--out", str(out), "--seeds", text,
                 "--quiet"]) == 2
    assert "'--seeds'" in capsys.readouterr().err
    assert not out.exists()


def test_every_shipped_bench_config_parses():
    from neslam.resources import config_path

    paths = sorted(config_path("bench.yaml").parent.glob("bench*.yaml"))
    assert "bench_table6.yaml" in {p.name for p in paths}
    for p in paths:
        assert bench_seeds(load_bench_config(p)), p


def test_shipped_table6_config_parses():
    from neslam.resources import config_path

    cfg = load_bench_config(config_path("bench_table6.yaml"))
    assert bench_seeds(cfg) == [0, 1, 2] and cfg.reference == "full"
    names = [m.name for m in cfg.methods]
    assert names[0] == "full" and "NICE-SLAM-like" in names and len(names) == 7
    assert {m.type for m in cfg.methods} == {"neslam"}
    assert [d.name for d in cfg.datasets][-1] == "tum_fr1_rpy_mid" and cfg.datasets[-1].optional
    from neslam.slam.config import load_config

    parts = {m.name: load_config(config_path("slam", "tum.yaml"), m.set, system=m.system)
             for m in cfg.methods}
    got = {n: (c.tracking.selector, c.prior.kind, c.field.sdf) for n, c in parts.items()}
    assert got["full"] == ("keypoints", "learned", True)
    assert got["(a) w/o D_theta"] == ("keypoints", "sensor", True)
    assert got["(b) w/o SDF"] == ("keypoints", "learned", False)
    assert got["NICE-SLAM-like"] == ("random", "sensor", True)
    assert not parts["(c) w/o refinement"].refine.enabled
    assert parts["(e) w/o ICP"].tracking.icp_weight == 0


# --- planning and assembling, no runs -------------------------------------------------------
def test_plan_runs_two_seeds(tmp_path):
    from neslam.bench.suite import locate_datasets

    cfg = parse_config(seeded_config(tmp_path))
    runs, _ = plan_runs(cfg, locate_datasets(cfg))
    # dataset, then seed, then method: each seed's reference row comes before its rivals
    assert [r.key for r in runs] == [("tiny", "odometry", 3), ("tiny", "tsdf_odometry", 3),
                                     ("tiny", "odometry", 7), ("tiny", "tsdf_odometry", 7)]
    assert [r.order for r in runs] == sorted(r.order for r in runs)
    assert [r.deps for r in runs] == [(), ("odometry",), (), ("odometry",)]


def test_assemble_ratios_per_seed(tmp_path):
    from neslam.bench.suite import locate_datasets

    cfg = parse_config(seeded_config(tmp_path))
    runs, skipped = plan_runs(cfg, locate_datasets(cfg))
    spf = [1.0, 3.0, 2.0, 8.0]  # odometry 3, tsdf 3, odometry 7, tsdf 7
    payloads = {r.key: payload({"method": r.method.name, "status": "ok", "notes": [],
                                "s_per_frame": s}, {"t": [0.0]})
                for r, s in zip(runs, spf)}
    res = assemble(cfg, runs, skipped, payloads, t_start=0.0)
    assert [r["seed"] for r in res["rows"]] == [3, 3, 7, 7]
    assert [r["time_ratio"] for r in res["rows"]] == [1.0, 3.0, 1.0, 4.0]
    assert list(res["series"]) == ["tiny/odometry (seed 3)", "tiny/tsdf_odometry (seed 3)",
                                   "tiny/odometry (seed 7)", "tiny/tsdf_odometry (seed 7)"]
    assert res["meta"]["seeds"] == SEEDS


def test_summary_leaves_failed_seeds_out():
    rows = [{"dataset": "d", "method": "m", "seed": 0, "status": "ok", "ate_rmse_cm": 1.0,
             "rpe_trans_cm": 0.5},
            {"dataset": "d", "method": "m", "seed": 1, "status": "failed: X: y",
             "ate_rmse_cm": 100.0},
            {"dataset": "d", "method": "m", "seed": 2, "status": "ok", "ate_rmse_cm": 2.0,
             "rpe_trans_cm": float("nan")},
            {"dataset": "d", "method": "*", "status": "skipped: gone", "notes": []}]
    (e,) = summarize(rows)
    assert (e["ok"], e["runs"], e["seeds"]) == (2, 3, [0, 1, 2])
    assert e["metrics"]["ate_rmse_cm"] == {"mean": 1.5, "std": 0.5, "n": 2}
    assert e["metrics"]["rpe_trans_cm"]["n"] == 1  # a NaN is no value
    for r in rows[:3]:
        r["notes"] = []
    md = results_markdown({"rows": rows, "meta": {"started": "x", "wall_s": 1.0, "cpu_count": 2,
                                                  "reference": "m", "rpe_delta": 30}})
    assert "| m | 1.50 ± 0.50 |" in md and "0.50 ± 0.00 (n=1)" in md and "| 2/3 ok |" in md


# --- a serial run with two seeds ------------------------------------------------------------
@pytest.fixture(scope="module")
def two_seed_run(tmp_path_factory):
    """The serial run, its report, and (run seed, seed of the track it got) of each TSDF run:
    the odometry runner tags its track with its seed."""
    from neslam.bench import methods

    root = tmp_path_factory.mktemp("seeds")
    fused = []

    def odometry(dataset, spec, ctx):
        out = real_odometry(dataset, spec, ctx)
        out.track.extra["seed"] = ctx.seed
        return out

    def tsdf(dataset, spec, ctx):
        fused.append((ctx.seed, ctx.tracks[spec.poses].extra["seed"]))
        return real_tsdf(dataset, spec, ctx)

    real_odometry, real_tsdf = methods.RUNNERS["odometry"], methods.RUNNERS["tsdf"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(methods.RUNNERS, "odometry", odometry)
        mp.setitem(methods.RUNNERS, "tsdf", tsdf)
        result = run_suite(parse_config(seeded_config(root / "cache")), root / "out",
                           progress=False)
    return result, write_report(result, root / "out"), fused


def test_two_seeds_give_a_row_and_folder_each(two_seed_run):
    result, paths, fused = two_seed_run
    assert [(r["method"], r["seed"]) for r in result["rows"]] == [
        ("odometry", 3), ("tsdf_odometry", 3), ("odometry", 7), ("tsdf_odometry", 7)]
    assert all(r["status"] == "ok" for r in result["rows"]), result["rows"]
    runs = paths["md"].parent / "runs" / "tiny"
    for seed in SEEDS:
        assert (runs / "odometry" / f"seed{seed}" / "trajectory.txt").is_file()
        assert (runs / "tsdf_odometry" / f"seed{seed}" / "mesh.ply").is_file()
    assert not (runs / "odometry" / "trajectory.txt").exists()
    assert fused == [(3, 3), (7, 7)]  # each seed's TSDF fused that seed's trajectory
    tsdf = [r for r in result["rows"] if r["method"] == "tsdf_odometry"]
    assert tsdf[0]["acc_cm"] != tsdf[1]["acc_cm"]  # the seed reached the mesh score
    assert [r["time_ratio"] for r in result["rows"] if r["method"] == "odometry"] == [1.0, 1.0]


def test_summary_is_numpy_mean_and_std(two_seed_run):
    _, paths, _ = two_seed_run
    data = json.loads(paths["json"].read_text())
    assert [(e["method"], e["ok"], e["runs"]) for e in data["summary"]] == [
        ("odometry", 2, 2), ("tsdf_odometry", 2, 2)]
    varied = 0
    for e in data["summary"]:
        rows = [r for r in data["rows"] if r["method"] == e["method"]]
        for key, _, _ in COLUMNS[1:]:
            vals = [r[key] for r in rows if r.get(key) is not None]
            if not vals:
                assert key not in e["metrics"]
                continue
            m = e["metrics"][key]
            assert m["n"] == len(vals) == 2, key
            assert m["mean"] == pytest.approx(np.mean(vals), rel=1e-12, abs=1e-12), key
            assert m["std"] == pytest.approx(np.std(vals), rel=1e-12, abs=1e-12), key
            varied += m["std"] > 0
    assert varied >= 2  # timings and the mesh scores differ by seed: not a trivial check
    assert {"ate_rmse_cm", "acc_cm", "s_per_frame"} <= {
        k for e in data["summary"] for k in e["metrics"]}
    md = paths["md"].read_text()
    assert "Mean ± std over seeds:" in md and "| 2/2 ok |" in md and "| seed |" in md
    acc = data["summary"][1]["metrics"]["acc_cm"]
    assert f"{acc['mean']:.2f} ± {acc['std']:.2f}" in md
