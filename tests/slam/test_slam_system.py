"""End-to-end runs on the tiny synthetic room: outputs, determinism, parallel mode, bad input."""

import json

import numpy as np
import pytest
import yaml

from neslam.cli import main as cli_main
from neslam.data import open_dataset, read_tum_trajectory
from neslam.data.frame import RGBDDataset, RGBDFrame
from neslam.errors import DataError
from neslam.slam import NeSLAM


class Edited(RGBDDataset):
    """A dataset with some frames' depth blanked and/or its GT removed."""

    def __init__(self, base, blank=(), no_gt=False):
        self.base, self.blank, self.no_gt = base, set(blank), no_gt
        self.root = base.root

    def __len__(self):
        return len(self.base)

    def __getitem__(self, i):
        f = self.base[i]
        depth = np.zeros_like(f.depth) if i in self.blank else f.depth
        return RGBDFrame(f.color, depth, f.intrinsics, None if self.no_gt else f.pose,
                         f.timestamp, f.index, f.depth_clean)

    @property
    def intrinsics(self):
        return self.base.intrinsics

    def timestamps(self):
        return self.base.timestamps()

    def gt_poses(self):
        gt = self.base.gt_poses()
        return np.full_like(gt, np.nan) if self.no_gt else gt


@pytest.fixture(scope="module")
def seq_run(tiny_room, fast_cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "seq"
    ds = open_dataset(tiny_room, max_frames=6)
    metrics = NeSLAM(fast_cfg("mode=sequential")).run(ds, out)
    return out, metrics, ds


def test_run_folder_has_all_outputs(seq_run):
    out, metrics, ds = seq_run
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["dataset"] == "synthetic" and cfg["mapping"]["iters"] == 3
    stamps, poses = read_tum_trajectory(out / "trajectory.txt")
    assert len(poses) == len(ds) and np.isfinite(poses).all()
    np.testing.assert_allclose(stamps, ds.timestamps(), atol=1e-6)
    assert (out / "mesh.ply").is_file()
    pngs = sorted(p.name for p in (out / "renders").glob("*.png"))
    assert len(pngs) == 3 and {p.split("_")[-1] for p in pngs} == {"color.png", "depth.png",
                                                                    "std.png"}
    priors = sorted(p.name for p in (out / "priors").glob("*.png"))
    assert {p.split("_")[-1] for p in priors} == {"depth.png", "std.png", "depth16.png"}
    import cv2

    d16 = cv2.imread(str(out / "priors" / priors[0].replace(priors[0].split("_")[-1],
                                                            "depth16.png")), -1)
    i = int(priors[0].split("_")[0])
    raw = ds[i].depth
    assert d16.dtype == np.uint16 and d16.shape == raw.shape
    np.testing.assert_allclose(d16 / 5000.0, np.where(raw > 0, raw, 0), atol=2e-4)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["errors"] == {}
    for key in ("ate_rmse_cm", "static_ate_cm"):
        assert np.isfinite(on_disk["trajectory"][key])
    img = on_disk["image"]
    assert img["reference_depth"] == "clean"
    # the headline map figures: rendered without a prior at eval_views poses over the run
    assert img["n_views"] == 4 and img["views"][0] == 0 and img["views"][-1] == len(ds) - 1
    assert img["keyframe_views"] < img["n_views"]
    for key in ("depth_l1_cm", "psnr_db", "mesh_depth_l1_cm", "mesh_hit_pct",
                "depth_l1_guided_cm", "psnr_guided_db"):
        assert np.isfinite(img[key]), key
    assert 0 <= on_disk["mesh"]["floaters_pct"] <= 100
    views = sorted((out / "mesh_views").glob("view_*.png"))
    assert len(views) == 1 and cv2.imread(str(views[0])).shape == (60, 80, 3)
    t = on_disk["timing"]
    assert t["frames"] == len(ds) and t["tracking_ms_per_iter"] > 0 and t["mapping_ms_per_iter"] > 0
    # the stages of the frame loop, and the whole process (this test's too) around the run
    assert {"load", "prior", "tracking", "mapping"} <= set(t["stages_s"])
    assert sum(t["stages_s"].values()) <= t["wall_s"] + 1e-6  # sequential: they do not overlap
    assert t["final_checkpoint_s"] > 0  # the finished map's checkpoint: after the loop, apart
    assert t["process_s"] > t["run_s"] > t["wall_s"] + t["finish_s"] - 1e-3
    # the finish rendered its views in one Python thread per core (output.threads=0)
    import os

    assert t["threads"] == 1 and t["finish_threads"] == os.cpu_count()
    ate = on_disk["trajectory"]["ate_rmse_cm"]
    assert metrics["trajectory"]["ate_rmse_cm"] == pytest.approx(ate)
    # first pose anchors the map at GT; tracking starts from there
    np.testing.assert_allclose(poses[0], ds.gt_poses()[0], atol=1e-6)
    # mesh.cull_frames: keyframes (the default) keeps no other frame's depth for the culling
    from neslam.slam.checkpoint import SavedRun

    assert SavedRun(out).state.cull_depths == {}


def test_culling_against_every_frame_keeps_their_depth(tiny_room, fast_cfg, tmp_path):
    import torch

    from neslam.slam.checkpoint import SavedRun

    ds = open_dataset(tiny_room, max_frames=5)
    m = NeSLAM(fast_cfg("mode=sequential", "mesh.cull_frames=all", "output.n_renders=0",
                        "output.mesh_views=0")).run(ds, tmp_path / "all")
    kept = SavedRun(tmp_path / "all").state.cull_depths
    assert sorted(kept) == list(range(len(ds))) and kept[0].shape == (15, 20)
    assert kept[0].dtype == torch.float16 and m["mesh"]["faces"] > 0


def test_sequential_is_deterministic(tiny_room, fast_cfg, tmp_path):
    ds = open_dataset(tiny_room, max_frames=4)
    lean = ("output.n_renders=0", "output.mesh=false")
    runs = {}
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        NeSLAM(fast_cfg(f"seed={seed}", *lean)).run(ds, tmp_path / name)
        runs[name] = read_tum_trajectory(tmp_path / name / "trajectory.txt")[1]
    np.testing.assert_array_equal(runs["a"], runs["b"])
    assert not np.array_equal(runs["a"], runs["c"])  # the seed really drives the sampling


def test_parallel_mode_is_deterministic_on_its_fixed_schedule(tiny_room, fast_cfg, tmp_path):
    ds = open_dataset(tiny_room, max_frames=7)
    cfg = fast_cfg("mode=parallel", "output.n_renders=0", "output.mesh=false",
                   "output.eval_views=0")
    every = cfg.mapping.every
    runs = {}
    for name in ("a", "b"):
        slam = NeSLAM(cfg)
        m = slam.run(ds, tmp_path / name)
        _, runs[name] = read_tum_trajectory(tmp_path / name / "trajectory.txt")
        assert m["timing"]["mode"] == "parallel" and m["timing"]["mapping_calls"] == 4
        # frame k + q tracks against the map after (q - 1) / every of job k's iterations
        # (every = 2, iters = 3, first_iters = 10; jobs at frames 0, 2, 4, 6), whatever the
        # threads' timing
        assert every == 2 and cfg.mapping.iters == 3 and cfg.mapping.first_iters == 10
        assert slam.state.track_map == {0: None, 1: (0, 10), 2: (0, 10), 3: (0, 10),
                                        4: (2, 1), 5: (2, 3), 6: (4, 1)}
    assert len(runs["a"]) == 7 and np.isfinite(runs["a"]).all()
    np.testing.assert_array_equal(runs["a"], runs["b"])


def test_parallel_schedule_tracks_only_maps_past_the_fine_stage():
    from neslam.slam.config import load_config
    from neslam.slam.system import consistent_from, publish_points

    cfg = load_config(None, ["mode=parallel", "mapping.every=5", "mapping.iters=15",
                             "mapping.first_iters=60", "mapping.fine_ratio=0.6"])
    # 15 iterations: mid stage 0-5, fine 6-8, colour 9-14; fit to track from 9 on
    assert consistent_from(15, 0.6) == 9
    assert publish_points(15, 5, 0.6) == [9, 12]
    assert publish_points(15, 5) == [3, 6, 9, 12]  # no stage floor: every frame's share
    slam = NeSLAM(cfg)
    slam._map_jobs = [0, 5, 10]
    keys = {i: slam._map_key(i) for i in range(1, 16)}
    assert [keys[i] for i in range(1, 6)] == [(0, 60)] * 5  # the first job, run up front
    # frames 6-8 would see job 5 inside its mid / fine stages: job 0's last map instead
    assert [keys[i] for i in range(6, 12)] == [(0, 60)] * 3 + [(5, 9), (5, 12), (5, 15)]
    assert [keys[i] for i in range(12, 16)] == [(5, 15)] * 2 + [(10, 9), (10, 12)]


def test_empty_depth_frame_is_skipped_and_logged(tiny_room, fast_cfg, tmp_path):
    ds = Edited(open_dataset(tiny_room, max_frames=5), blank={2})
    m = NeSLAM(fast_cfg("output.n_renders=0", "output.mesh=false")).run(ds, tmp_path / "r")
    assert m["mapping"]["skipped_frames"] == [2]
    assert "frame 2" in (tmp_path / "r" / "log.txt").read_text()
    _, poses = read_tum_trajectory(tmp_path / "r" / "trajectory.txt")
    assert len(poses) == 5 and np.isfinite(poses).all()


def test_mapping_only_uses_gt_and_needs_it(tiny_room, fast_cfg, tmp_path):
    ds = open_dataset(tiny_room, max_frames=4)
    # bundle adjustment asked for: the ground-truth poses still stay as they are
    m = NeSLAM(fast_cfg("mapping_only=true", "output.n_renders=0", "mapping.pose_lr=0.01")).run(
        ds, tmp_path / "m")
    _, poses = read_tum_trajectory(tmp_path / "m" / "trajectory.txt")
    np.testing.assert_allclose(poses, ds.gt_poses(), atol=1e-6)
    assert "bundle_adjustment" not in m["mapping"]
    assert m["trajectory"]["ate_rmse_cm"] < 1e-3
    with pytest.raises(DataError, match="ground-truth"):
        NeSLAM(fast_cfg("mapping_only=true")).run(Edited(ds, no_gt=True), tmp_path / "x")
    assert not (tmp_path / "x").exists()  # refused before anything was written


def test_cli_run_and_bad_override(tiny_room, fast_overrides, tmp_path, capsys):
    sets = [a for item in fast_overrides + ["output.n_renders=0"] for a in ("--set", item)]
    rc = cli_main(["run", str(tiny_room), "--out", str(tmp_path / "cli"), "--max-frames", "3",
                   "--seed", "2", *sets])
    assert rc == 0
    assert yaml.safe_load((tmp_path / "cli" / "config.yaml").read_text())["seed"] == 2
    assert "ate_rmse_cm" in capsys.readouterr().out
    rc = cli_main(["run", str(tiny_room), "--out", str(tmp_path / "bad"), "--set",
                   "mapping.iters=-3"])
    assert rc == 2
    assert "mapping.iters" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_odometry_motion_prior_run_falls_back_on_a_blank_frame(tiny_room, fast_cfg, tmp_path):
    ds = Edited(open_dataset(tiny_room, max_frames=5), blank={2})
    cfg = fast_cfg("tracking.motion_prior=odometry", "output.n_renders=0", "output.mesh=false")
    m = NeSLAM(cfg).run(ds, tmp_path / "r")
    assert m["tracking"]["motion_prior"] == "odometry"
    assert 2 in m["tracking"]["odometry_failed_frames"]
    assert "frame 2: RGB-D odometry failed" in (tmp_path / "r" / "log.txt").read_text()
    _, poses = read_tum_trajectory(tmp_path / "r" / "trajectory.txt")
    assert len(poses) == 5 and np.isfinite(poses).all()
    # the clean frames do get the odometry guess
    assert len(m["tracking"]["odometry_failed_frames"]) < 4


def _random_walk_poses(rng, n: int) -> np.ndarray:
    """``(n, 4, 4)`` camera-to-world poses of a random walk in rotation and translation."""
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.02, size=(n, 3)), 0)
                                            ).as_matrix()
    poses[:, :3, 3] = np.cumsum(rng.normal(scale=0.02, size=(n, 3)), 0)
    return poses


def test_trajectory_metrics_report_the_scale_drift_of_an_estimate():
    from neslam.slam.outputs import trajectory_metrics

    n = 90
    gt = _random_walk_poses(np.random.default_rng(0), n)
    est = gt.copy()
    est[:, :3, 3] *= 1.25  # a camera path a quarter too long
    stamps = np.arange(n) * 0.033
    m = trajectory_metrics(stamps, gt, stamps, est)
    assert m["sim3_scale"] == pytest.approx(0.8, abs=1e-6)
    assert m["ate_sim3_cm"] < 1e-6 < m["ate_rmse_cm"]
    same = trajectory_metrics(stamps, gt, stamps, gt)
    assert same["sim3_scale"] == pytest.approx(1.0) and same["ate_sim3_cm"] < 1e-6


def test_trajectory_metrics_report_rpe_on_every_pair_too():
    from scipy.spatial.transform import Rotation

    from neslam.eval.trajectory import align_trajectory, rpe
    from neslam.slam.outputs import trajectory_metrics

    rng = np.random.default_rng(1)
    n = 100
    gt = _random_walk_poses(rng, n)
    est = gt.copy()
    est[:, :3, :3] = est[:, :3, :3] @ Rotation.from_rotvec(
        rng.normal(scale=0.01, size=(n, 3))).as_matrix()
    stamps = np.arange(n) * 0.033
    m = trajectory_metrics(stamps, gt, stamps, est, rpe_delta=30)
    aligned, _ = align_trajectory(gt, est, "se3")
    every = rpe(gt, aligned, 30, all_pairs=True)
    assert every["n"] == n - 30 and m["rpe"]["n"] == 3
    assert m["rpe30_all_pairs_rot_rmse_deg"] == pytest.approx(every["rot_rmse"])
    assert m["rpe30_all_pairs_trans_rmse_cm"] == pytest.approx(100 * every["trans_rmse"])
    assert m["rpe30_all_pairs_rot_rmse_deg"] != pytest.approx(m["rpe30_rot_rmse_deg"])


def test_bundle_adjusted_poses_reach_the_trajectory(tiny_room, fast_cfg, tmp_path):
    ds = open_dataset(tiny_room)
    slam = NeSLAM(fast_cfg("mapping.pose_lr=0.002", "output.n_renders=0", "output.mesh=false"))
    m = slam.run(ds, tmp_path / "ba")
    ba = m["mapping"]["bundle_adjustment"]
    assert ba["pose_updates"] > 0 and ba["mean_shift_cm"] > 0
    _, traj = read_tum_trajectory(tmp_path / "ba" / "trajectory.txt")
    st = slam.state
    for kf in st.keyframes:  # the file holds each keyframe's final, refined pose
        np.testing.assert_allclose(traj[st.position[kf.index]], kf.pose.double().numpy(),
                                   atol=1e-5)
    assert np.allclose(traj[0], ds[0].pose, atol=1e-5)  # frame 0 anchors the map


def test_bundle_adjustment_in_parallel_mode(tiny_room, fast_cfg, tmp_path):
    ds = open_dataset(tiny_room, max_frames=6)
    slam = NeSLAM(fast_cfg("mode=parallel", "mapping.pose_lr=0.002", "output.n_renders=0",
                           "output.mesh=false"))
    m = slam.run(ds, tmp_path / "par")
    _, traj = read_tum_trajectory(tmp_path / "par" / "trajectory.txt")
    assert len(traj) == 6 and np.isfinite(traj).all()
    assert m["mapping"]["bundle_adjustment"]["pose_updates"] > 0
    for kf in slam.state.keyframes:  # applied by the tracking thread, the last ones at the end
        np.testing.assert_allclose(traj[slam.state.position[kf.index]],
                                   kf.pose.double().numpy(), atol=1e-5)


def test_frames_after_a_refined_keyframe_move_with_it(fast_cfg):
    import threading
    from types import SimpleNamespace

    import torch

    from neslam.geometry import pose_inverse, se3_exp
    from neslam.slam.system import RunState

    slam = NeSLAM(fast_cfg())
    slam._lock = threading.Lock()
    poses = [se3_exp(torch.tensor([[0.01 * i, 0.0, 0.002 * i, 0.0, 0.03 * i, 0.0]]).double())[0]
             for i in range(6)]
    st = slam.state = RunState(poses=list(poses), indices=list(range(6)),
                               position={i: i for i in range(6)})
    st.keyframes = [SimpleNamespace(index=0, pose=poses[0].float()),
                    SimpleNamespace(index=3, pose=poses[3].float())]
    new0 = poses[0] @ se3_exp(torch.tensor([[0.0, 0.02, 0.0, 0.05, 0.0, 0.0]]).double())[0]
    st.refined = {0: new0}
    slam._apply_refined()
    # the keyframe takes its refined pose too (parallel mode refines copies of it)
    torch.testing.assert_close(st.keyframes[0].pose, new0.float())
    assert torch.equal(st.keyframes[1].pose, poses[3].float())
    C = new0 @ pose_inverse(poses[0])
    for i in (1, 2):  # tracked from keyframe 0: moved with it, their relative pose kept
        torch.testing.assert_close(pose_inverse(st.poses[0]) @ st.poses[i],
                                   pose_inverse(poses[0]) @ poses[i])
        torch.testing.assert_close(st.poses[i], C @ poses[i])
    for i in (3, 4, 5):  # keyframe 3 and what follows it stay
        assert torch.equal(st.poses[i], poses[i])
    assert st.refined == {}


def test_finish_renders_views_in_threads_with_the_same_figures(tiny_room, fast_cfg, tmp_path):
    import trimesh

    from neslam.slam.outputs import map_metrics

    ds = open_dataset(tiny_room, max_frames=5)
    slam = NeSLAM(fast_cfg("output.n_renders=0", "output.eval_views=5"))
    slam.run(ds, tmp_path / "r")
    mesh = trimesh.load(tmp_path / "r" / "mesh.ply", process=False)
    figures = {}
    for threads in (1, 2):
        slam.cfg.output.threads = threads
        figures[threads] = map_metrics(slam, ds, mesh)
    assert figures[1]["n_views"] == 5 and np.isfinite(figures[1]["depth_l1_cm"])
    assert figures[1] == figures[2]


def test_end_to_end_bounds_on_ate_and_the_map(tiny_room, fast_cfg, tmp_path):
    """The whole system on the tiny room, velocity prior (no odometry to lean on): tracking
    must beat a camera that never moves by far, and the map rendered alone must be close to
    the room. Throwing the tracked pose away (tracking.iters=0) fails both bounds. Three seeds:
    on 8 frames of 80x60 one seed's ATE ratio ranges 0.19-0.59 (measured), so the median is
    bounded. VolSDF beta is the synthetic preset's, as this is a synthetic room."""
    ratios = []
    for seed in (0, 1, 2):
        cfg = fast_cfg("mode=sequential", "dataset=synthetic", "tracking.motion_prior=velocity",
                       "field.beta_init=0.01", "output.mesh_views=0", "output.n_renders=0",
                       f"seed={seed}")
        m = NeSLAM(cfg).run(open_dataset(tiny_room), tmp_path / f"r{seed}")
        t, img = m["trajectory"], m["image"]
        ratios.append(t["ate_rmse_cm"] / t["static_ate_cm"])
        assert img["depth_l1_cm"] < 6.5 and img["psnr_db"] > 15.0, (seed, img)
    assert sorted(ratios)[1] < 0.4, ratios


def test_run_returns_a_record_that_the_finish_reads_alone(seq_run, tmp_path):
    # the record holds what the outputs need: the finish run again from it alone, into
    # another folder, writes the same figures, with no system behind it
    import torch

    from neslam.slam.outputs import RunFolder, finish_run
    from neslam.slam.record import RunRecord

    out, rec, ds = seq_run
    assert isinstance(rec, RunRecord)
    _, poses = read_tum_trajectory(out / "trajectory.txt")
    np.testing.assert_allclose(rec.poses, poses, atol=1e-6)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert rec["trajectory"]["ate_rmse_cm"] == pytest.approx(on_disk["trajectory"]["ate_rmse_cm"])
    kf_idx = [kf.index for kf in rec.keyframes]
    assert sorted(rec.priors()) == sorted(kf_idx)
    # priors/ and the guided figures are of keyframes, with the prior mapping used
    assert set(on_disk["image"]["guided_frames"]) <= set(kf_idx)
    D, _ = rec.priors()[kf_idx[0]]
    assert torch.equal(D, rec.keyframes[0].depth)
    again = finish_run(rec, RunFolder(tmp_path / "again"), ds, ds.gt_poses())
    for key in ("depth_l1_cm", "psnr_db", "depth_l1_guided_cm"):
        assert again["image"][key] == pytest.approx(on_disk["image"][key], rel=1e-6), key
    assert (tmp_path / "again" / "mesh.ply").is_file()
    assert again["mapping"]["keyframes"] == on_disk["mapping"]["keyframes"]


def load_benchmark(name: str):
    """The module of ``benchmarks/<name>.py`` (benchmarks are scripts, not a package)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_color_capacity_benchmark_trains_a_fresh_colour_field(seq_run, tmp_path):
    bench = load_benchmark("color_capacity")
    out, _, _ = seq_run
    for steps in (0, 40):
        assert bench.main([str(out), "base:", "--steps", str(steps), "--points", "512",
                           "--held", "2", "--out", str(tmp_path / f"s{steps}")]) == 0
    r0, r40 = (json.loads((tmp_path / f"s{s}" / "results.json").read_text())["variants"][0]
               for s in (0, 40))
    assert r40["train_psnr_db"] > r0["train_psnr_db"] + 1.0  # training the fresh field helps
    assert np.isfinite(r40["held_psnr_db"])


def test_render_errors_benchmark_splits_the_runs_own_depth_l1(seq_run, tmp_path):
    bench = load_benchmark("render_errors")
    out, _, _ = seq_run
    assert bench.main([str(out), "--out", str(tmp_path / "re")]) == 0
    res = json.loads((tmp_path / "re" / "results.json").read_text())
    on_disk = json.loads((out / "metrics.json").read_text())["image"]
    b = res["breakdown"]
    # the same views and pixels as the finish: its figure again, and the parts add up to it
    assert b["depth_l1_cm"] == pytest.approx(on_disk["depth_l1_cm"], rel=1e-6)
    assert sum(r["pixels_pct"] for r in b["bands"]) == pytest.approx(100.0)
    assert sum(r["error_share_pct"] for r in b["bands"]) == pytest.approx(100.0)
    assert b["bands"][-1]["to_m"] is None and b["bands"][-2]["to_m"] <= b["bands"][-1]["from_m"]
    k = res["front_points"]
    assert k["disagree_pct"] + k["free_only_pct"] + k["unseen_pct"] <= 100.0 + 1e-6
    assert (tmp_path / "re" / "results.md").read_text().startswith("# Honest Depth L1")


def test_render_errors_benchmark_scores_against_the_pseudo_gt(seq_run, tmp_path):
    bench = load_benchmark("render_errors")
    out, _, _ = seq_run
    assert bench.main([str(out), "--out", str(tmp_path / "re"), "--reference", "pseudo-gt",
                       "--pgt-cache", str(tmp_path / "pgt")]) == 0
    res = json.loads((tmp_path / "re" / "results.json").read_text())
    frame_ref = json.loads((out / "metrics.json").read_text())["image"]
    assert res["reference"] == "pseudo-gt" and list((tmp_path / "pgt").glob("pgt_*.npz"))
    b = res["breakdown"]
    # scored on the trusted pseudo-GT pixels, not on the frames' own depth
    assert 0 < b["pixels"] and np.isfinite(b["depth_l1_cm"])
    assert b["depth_l1_cm"] != pytest.approx(frame_ref["depth_l1_cm"], rel=1e-6)
