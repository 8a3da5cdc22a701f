"""Durable runs: checkpoints, resume, clean stops, the run folder's status and policy."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from neslam.errors import DataError, OutputError, RunInterrupted
from neslam.slam.system import NeSLAM

REPO = Path(__file__).resolve().parents[2]


def _lines(p: Path) -> list[str]:
    return [x for x in p.read_text().splitlines() if x and not x.startswith("#")]


class Faulty:
    """A dataset that, when frame ``at`` is loaded, sends ``signal`` to this process or
    raises ``error``: a stop at a known frame, without timing."""

    def __init__(self, dataset, at: int, sig=None, error=None):
        self.d, self.at, self.sig, self.error = dataset, at, sig, error

    def __len__(self):
        return len(self.d)

    def __getitem__(self, i):
        if i == self.at:
            if self.error is not None:
                raise self.error
            os.kill(os.getpid(), self.sig)
        return self.d[i]

    def __getattr__(self, name):
        return getattr(self.d, name)


@pytest.fixture(scope="module")
def room12(tmp_path_factory):
    from neslam.data.synth import generate

    return generate(tmp_path_factory.mktemp("durable") / "room", n_frames=12, width=80,
                    height=60, seed=0, noise="default", photo_dir=None, progress=False)


@pytest.mark.parametrize("mode,sig", [("parallel", signal.SIGINT),
                                      ("sequential", signal.SIGTERM)])
def test_stop_on_a_signal_saves_the_work_and_resume_matches_an_uninterrupted_run(
        room12, fast_cfg, tmp_path, mode, sig):
    from neslam.data import open_dataset

    cfg = fast_cfg(f"mode={mode}", "output.checkpoint_every=4", "output.mesh=false",
                   "output.n_renders=0", "output.eval_views=0")
    ds = open_dataset(room12)
    NeSLAM(cfg).run(ds, tmp_path / "full")
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN where the suite runs as a background job
    with pytest.raises(RunInterrupted, match="continue with: neslam run --resume"):
        NeSLAM(cfg).run(Faulty(ds, 6, sig), tmp_path / "cut")
    cut = tmp_path / "cut"
    info = json.loads((cut / "run.json").read_text())
    # the signal arrives while frame 6 loads: that frame finishes, then the loop stops
    assert info["status"] == "interrupted" and info["frames_done"] == 7
    assert info["checkpoint"]["next_frame"] == 7
    assert len(_lines(cut / "trajectory.txt")) == 7
    m = json.loads((cut / "metrics.json").read_text())
    assert m["status"] == "interrupted" and m["frames_done"] == 7
    assert np.isfinite(m["trajectory"]["ate_rmse_cm"])
    assert signal.getsignal(signal.SIGINT) is before  # put back
    NeSLAM(cfg).run(ds, cut, resume=True)
    full = (tmp_path / "full" / "trajectory.txt").read_text()
    assert (cut / "trajectory.txt").read_text() == full
    assert json.loads((cut / "run.json").read_text())["status"] == "finished"


def test_sigkill_then_resume_is_bit_identical(room12, fast_overrides, tmp_path):
    sets = [x for s in fast_overrides + ["output.checkpoint_every=3", "output.mesh=false"]
            for x in ("--set", s)]
    cmd = [sys.executable, "-m", "neslam.cli", "run", str(room12), "--sequential", *sets]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    subprocess.run(cmd + ["--out", str(tmp_path / "full")], check=True, capture_output=True,
                   env=env, cwd=REPO)
    cut = tmp_path / "cut"
    p = subprocess.Popen(cmd + ["--out", str(cut)], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, env=env, cwd=REPO)
    t0 = time.time()
    while time.time() - t0 < 120:
        try:
            if json.loads((cut / "run.json").read_text()).get("checkpoint", {}).get(
                    "next_frame", 0) >= 6:
                break
        except (FileNotFoundError, ValueError):
            pass
        time.sleep(0.01)
    p.send_signal(signal.SIGKILL)
    p.wait()
    info = json.loads((cut / "run.json").read_text())
    assert info["status"] == "running"  # what a killed run leaves: not "finished"
    # every frame tracked before the kill is in the trajectory, flushed line by line
    assert len(_lines(cut / "trajectory.txt")) >= info["checkpoint"]["next_frame"]
    r = subprocess.run([sys.executable, "-m", "neslam.cli", "run", "--resume", str(cut)],
                       capture_output=True, text=True, env=env, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    full = (tmp_path / "full" / "trajectory.txt").read_text()
    assert (cut / "trajectory.txt").read_text() == full
    assert len(_lines(cut / "trajectory.txt")) == 12


def test_a_fault_inside_the_run_keeps_the_frames_before_it(room12, fast_cfg, tmp_path):
    from neslam.data import open_dataset

    cfg = fast_cfg("mode=sequential", "output.mesh=false", "output.n_renders=0",
                   "output.eval_views=0", "output.checkpoint_s=1e6")
    ds = open_dataset(room12)
    err = DataError("cannot decode image (corrupt or truncated file?)", "rgb/x.png")
    with pytest.raises(DataError, match="rgb/x.png"):
        NeSLAM(cfg).run(Faulty(ds, 5, error=err), tmp_path / "run")
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["status"] == "failed" and "rgb/x.png" in info["error"]
    # the fault came at a frame boundary: the state then is saved, nothing is lost
    assert info["checkpoint"]["next_frame"] == 5
    assert len(_lines(tmp_path / "run" / "trajectory.txt")) == 5
    NeSLAM(cfg).run(ds, tmp_path / "run", resume=True)
    NeSLAM(cfg).run(ds, tmp_path / "full")
    assert (tmp_path / "run" / "trajectory.txt").read_text() == \
        (tmp_path / "full" / "trajectory.txt").read_text()


def test_run_folder_policy(tiny_room, fast_cfg, tmp_path):
    from neslam.data import open_dataset

    cfg = fast_cfg("output.mesh=false", "output.n_renders=1", "output.eval_views=0")
    ds = open_dataset(tiny_room, max_frames=3)
    run = tmp_path / "run"
    NeSLAM(cfg).run(ds, run)
    (run / "renders" / "stale.png").write_bytes(b"old")
    before = (run / "trajectory.txt").read_text()
    with pytest.raises(OutputError, match="not empty"):
        NeSLAM(cfg).run(ds, run)
    assert (run / "trajectory.txt").read_text() == before  # the refused run wrote nothing
    with pytest.raises(OutputError, match="already finished"):
        NeSLAM(cfg).run(ds, run, resume=True)
    NeSLAM(cfg).run(ds, run, overwrite=True)
    assert not (run / "renders" / "stale.png").exists()
    assert json.loads((run / "run.json").read_text())["status"] == "finished"
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(OutputError, match="refusing to clear"):
        NeSLAM(cfg).run(ds, other, overwrite=True)
    assert (other / "notes.txt").read_text() == "keep"
    # a run folder whose process still runs is not resumed beside it
    info = json.loads((run / "run.json").read_text())
    info.update(status="running", pid=os.getppid())
    (run / "run.json").write_text(json.dumps(info))
    with pytest.raises(OutputError, match="still going"):
        NeSLAM(cfg).run(ds, run, resume=True)


def test_resume_refuses_other_frames(tiny_room, fast_cfg, tmp_path):
    from neslam.data import open_dataset

    cfg = fast_cfg("output.mesh=false", "output.n_renders=0", "output.eval_views=0",
                   "output.checkpoint_every=2")
    ds = open_dataset(tiny_room)
    with pytest.raises(RunInterrupted):
        NeSLAM(cfg).run(Faulty(ds, 3, signal.SIGINT), tmp_path / "run")
    with pytest.raises(DataError, match="not the frames this run started on"):
        NeSLAM(cfg).run(open_dataset(tiny_room, max_frames=5), tmp_path / "run", resume=True)


def test_device_without_cuda_is_one_line_before_anything_is_written(tiny_room, tmp_path,
                                                                    capsys):
    import torch

    from neslam.cli import main

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    rc = main(["run", str(tiny_room), "--device", "cuda", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [err[0]] and "'cuda' is not available" in err[0]
    assert not (tmp_path / "r").exists()


def test_mapping_turn_of_a_frame_without_depth_goes_to_the_next(tiny_room, fast_cfg,
                                                                tmp_path):
    from neslam.data import open_dataset

    class Blank:
        def __init__(self, d):
            self.d = d

        def __len__(self):
            return len(self.d)

        def __getitem__(self, i):
            f = self.d[i]
            if i == 4:  # a mapping turn (mapping.every=2)
                f.depth[:] = 0
            return f

        def __getattr__(self, name):
            return getattr(self.d, name)

    cfg = fast_cfg("mode=sequential", "output.mesh=false", "output.n_renders=0")
    ds = open_dataset(tiny_room)
    full = NeSLAM(cfg)
    full.run(ds, tmp_path / "a")
    blank = NeSLAM(cfg)
    m = blank.run(Blank(ds), tmp_path / "b")
    assert m["mapping"]["handed_over"] == [[4, 5]]
    assert blank.mapper.stats.calls == full.mapper.stats.calls  # no map update lost
    assert "maps in place of frame 4" in (tmp_path / "b" / "log.txt").read_text()


def test_render_and_mesh_from_the_checkpoint(tiny_room, fast_overrides, tmp_path, capsys):
    from neslam.cli import main

    run = tmp_path / "run"
    sets = [x for s in fast_overrides for x in ("--set", s)]
    assert main(["run", str(tiny_room), "--out", str(run), *sets]) == 0
    (done,) = sorted(run.glob("renders/frame_*_color.png"))
    i = int(done.name.split("_")[1])
    step = 2  # output.render_step
    assert main(["render", str(run), "--frames", str(i), "--step", str(step),
                 "--out", str(tmp_path / "again")]) == 0
    # the same map, the same deterministic samples: the finish's own render, byte for byte
    assert (tmp_path / "again" / done.name).read_bytes() == done.read_bytes()
    for kind in ("depth", "std"):
        assert (tmp_path / "again" / done.name.replace("color", kind)).is_file()
    traj = run / "trajectory.txt"
    assert main(["render", str(run), "--pose", str(traj), "--step", "4",
                 "--out", str(tmp_path / "poses")]) == 0
    assert len(list((tmp_path / "poses").glob("pose_*_color.png"))) == len(_lines(traj))
    assert main(["mesh", str(run), "--voxel", "0.1", "--out", str(tmp_path / "m.ply")]) == 0
    import trimesh

    mesh = trimesh.load(tmp_path / "m.ply")
    assert len(mesh.faces) > 100
    assert "0.1 m" in capsys.readouterr().out
