"""Bad input, as a user meets it: each case breaks one thing in a tiny generated room (or in
the command line) and runs the ``neslam`` command line on it as its own process.

A case passes when the command exits with the expected code, prints no traceback, its one
error line says what the case expects, and nothing done before the fault is lost: a refused
run leaves no folder behind, and a check per case sees an earlier run left intact, the frames
tracked before a stop kept, a resumed run finished.
Writes ``OUT/results.json`` and ``OUT/results.md`` (the README's table). The same cases run
in-process in ``tests/test_bad_input.py`` (all but the signal ones, which
``tests/slam/test_durable_runs.py`` covers).

    .venv/bin/python benchmarks/bad_input.py --out runs/bad_input
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from neslam.slam.config import SMOKE_OVERRIDES

REPO = Path(__file__).resolve().parents[1]

# small and quick: the point is the handling, not the map
FAST = [*SMOKE_OVERRIDES, "output.checkpoint_every=2"]
SETS = [x for s in FAST for x in ("--set", s)]


@dataclass
class Case:
    """``args`` of ``neslam``; the exit code and a piece of the error line expected;
    ``check(data, run) -> problem or None``: that nothing done before the fault was lost;
    ``signal``: sent once the run has tracked ``after`` frames (process mode only)."""

    name: str
    args: list
    rc: int = 2
    msg: str = ""
    check: object = None
    signal: str | None = None
    after: int = 3
    then: list = field(default_factory=list)  # a second command run after the first


def _lines(path: Path) -> list[str]:
    return [x for x in path.read_text().splitlines() if x.strip() and not x.startswith("#")]


def _rewrite(path: Path, fn) -> None:
    """Apply ``fn(data lines) -> lines`` to a listing, keeping its comments."""
    text = path.read_text().splitlines()
    head = [x for x in text if x.startswith("#")]
    path.write_text("\n".join(head + fn([x for x in text if x and not x.startswith("#")]))
                    + "\n")


def _image(data: Path, listing: str, k: int) -> Path:
    return data / _lines(data / listing)[k].split()[1]


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    assert ok
    path.write_bytes(buf.tobytes())


def _untouched(run: Path, names=("trajectory.txt", "metrics.json", "mesh.ply")):
    def check(data, _run):
        missing = [n for n in names if not (run / n).is_file()]
        return f"earlier run lost {missing}" if missing else None
    return check


def _no_folder(run: Path):
    def check(data, _run):
        return f"{run} was created" if run.exists() else None
    return check


def _kept(min_frames: int, status: str, checkpoint: bool = True):
    def check(data, run):
        info = json.loads((run / "run.json").read_text())
        n = len(_lines(run / "trajectory.txt"))
        problems = []
        if info.get("status") != status:
            problems.append(f"status {info.get('status')}")
        if n < min_frames:
            problems.append(f"{n} trajectory lines < {min_frames}")
        if checkpoint and not (run / "checkpoint.pt").is_file():
            problems.append("no checkpoint")
        if json.loads((run / "metrics.json").read_text()).get("status") != status:
            problems.append("metrics.json without the status")
        return "; ".join(problems) or None
    return check


def _finished(data, run):
    info = json.loads((run / "run.json").read_text())
    m = json.loads((run / "metrics.json").read_text())
    n = len(_lines(run / "trajectory.txt"))
    if info.get("status") != "finished" or m.get("status") != "finished" or \
            n != info.get("frames"):
        return f"status {info.get('status')}, {n} of {info.get('frames')} frames"
    return None


def cases(data: Path, run: Path, base_run: Path) -> list[Case]:
    """The cases; each call's ``data`` is a fresh copy of the room, ``run`` a fresh path and
    ``base_run`` a finished run folder (to resume, reuse or re-render)."""
    d, r = str(data), str(run)
    go = ["run", d, "--out", r, *SETS]
    out: list[Case] = []

    def add(name, setup, *a, **kw):
        out.append((name, setup, a, kw))

    # --- the dataset's files ---------------------------------------------------------------
    add("dataset folder missing", None, ["run", d + "_nowhere", "--out", r], msg="not found")
    add("rgb.txt missing", lambda: (data / "rgb.txt").unlink(), go, msg="rgb.txt")
    add("depth.txt missing", lambda: (data / "depth.txt").unlink(), go, msg="depth.txt")
    add("rgb.txt line malformed",
        lambda: _rewrite(data / "rgb.txt", lambda x: x[:3] + ["16000x0000.1 rgb/a.png"]
                         + x[3:]), go, msg="rgb.txt:6")
    add("listed colour image missing", lambda: _image(data, "rgb.txt", 5).unlink(), go,
        msg="does not exist")
    add("corrupt colour PNG at frame 5",
        lambda: _image(data, "rgb.txt", 5).write_bytes(b"not a png at all" * 10), go,
        msg="rgb.txt:", check=_no_folder(run))
    add("truncated colour PNG at frame 5",
        lambda: _image(data, "rgb.txt", 5).write_bytes(
            _image(data, "rgb.txt", 5).read_bytes()[:300]), go, msg="truncated",
        check=_no_folder(run))
    add("empty depth PNG at frame 4", lambda: _image(data, "depth.txt", 4).write_bytes(b""),
        go, msg="empty", check=_no_folder(run))
    add("8-bit depth PNG", lambda: _write_png(_image(data, "depth.txt", 2),
                                              np.full((60, 80), 100, np.uint8)), go,
        msg="16-bit")
    add("colour image as depth", lambda: _write_png(_image(data, "depth.txt", 2),
                                                    np.zeros((60, 80, 3), np.uint16)), go,
        msg="single-channel")
    add("16-bit colour PNG", lambda: _write_png(_image(data, "rgb.txt", 1),
                                                np.zeros((60, 80, 3), np.uint16)), go,
        msg="8-bit")
    add("depth of another size at frame 6", lambda: _write_png(
        _image(data, "depth.txt", 6), np.zeros((30, 40), np.uint16)), go, msg="40x30")
    add("every colour image of another size than the camera",
        lambda: [_write_png(data / x.split()[1], np.zeros((30, 40, 3), np.uint8))
                 for x in _lines(data / "rgb.txt")], go, msg="8 of 24 files are bad")
    add("three bad files: all reported at once", lambda: (
        _image(data, "rgb.txt", 1).write_bytes(b"x" * 50),
        _image(data, "depth.txt", 3).write_bytes(b""),
        _write_png(_image(data, "depth.txt", 7), np.zeros((60, 80), np.uint8))), go,
        msg="3 of 24 files are bad")
    add("no colour/depth pairs within 0.02 s", lambda: _rewrite(
        data / "depth.txt", lambda x: [f"{float(v.split()[0]) + 5:.6f} {v.split()[1]}"
                                       for v in x]), go, msg="no colour/depth pairs")
    add("duplicate timestamps in rgb.txt",
        lambda: _rewrite(data / "rgb.txt", lambda x: x[:4] + [x[3]] + x[4:]), go,
        msg="repeats line")
    add("NaN in groundtruth.txt", lambda: _rewrite(
        data / "groundtruth.txt", lambda x: x[:2] + [x[2].split()[0] + " nan 0 0 0 0 0 1"]
        + x[3:]), go, msg="groundtruth.txt:")
    add("garbage line in groundtruth.txt", lambda: _rewrite(
        data / "groundtruth.txt", lambda x: x[:2] + ["hello world"] + x[2:]), go,
        msg="groundtruth.txt:")
    add("intrinsics.json not JSON", lambda: (data / "intrinsics.json").write_text("{fx: 1"),
        go, msg="not valid JSON")
    add("intrinsics.json without fy",
        lambda: (data / "intrinsics.json").write_text(json.dumps(
            {k: v for k, v in json.loads((data / "intrinsics.json").read_text()).items()
             if k != "fy"})), go, msg="missing field")
    add("intrinsics.json with negative fx",
        lambda: (data / "intrinsics.json").write_text(json.dumps(
            {**json.loads((data / "intrinsics.json").read_text()), "fx": -5})), go,
        msg="fx")
    # --- sequences that are odd but valid: they run ----------------------------------------
    add("dropped frames (every 3rd missing)",
        lambda: _rewrite(data / "rgb.txt", lambda x: [v for k, v in enumerate(x) if k % 3 != 2]),
        go, rc=0, check=_finished)
    add("1-frame sequence", None, go + ["--max-frames", "1"], rc=0, check=_finished)
    add("2-frame sequence", None, go + ["--max-frames", "2"], rc=0, check=_finished)
    add("frame without depth on a mapping turn", lambda: _write_png(
        _image(data, "depth.txt", 2), np.zeros((60, 80), np.uint16)), go, rc=0,
        check=lambda dd, rr: None if json.loads((rr / "metrics.json").read_text())[
            "mapping"]["handed_over"] == [[2, 3]] else "mapping turn not handed over")
    # --- the command line and the config ---------------------------------------------------
    add("config value out of range", None, go + ["--set", "mapping.iters=-1"],
        msg="mapping.iters", check=_no_folder(run))
    add("unknown config key", None, go + ["--set", "mapping.nope=1"], msg="mapping.nope")
    add("typo in a neural-field key (field.*)", None, go + ["--set", "field.sdff=1"],
        msg="field.sdff", check=_no_folder(run))
    add("config value of the wrong type", None, go + ["--set", "tracking.lr=abc"],
        msg="tracking.lr")
    add("config file missing", None, go + ["--config", d + "/none.yaml"], msg="not found")
    add("config file not YAML", lambda: (data / "bad.yaml").write_text("a: [1, 2\n"),
        go + ["--config", d + "/bad.yaml"], msg="invalid YAML")
    add("--resolution 0x10", None, go + ["--resolution", "0x10"], msg="resolution")
    add("--max-frames 0", None, go + ["--max-frames", "0"], msg="max_frames")
    add("--stride 0", None, go + ["--stride", "0"], msg="stride")
    add("--device tpu", None, go + ["--device", "tpu"], msg="device")
    add("--device cuda without CUDA", None, go + ["--device", "cuda"], msg="not available",
        check=_no_folder(run))
    # --- outputs ---------------------------------------------------------------------------
    add("--out is a file", lambda: (run.parent.mkdir(parents=True, exist_ok=True),
                                    run.write_text("x")), go, msg="is a file")
    add("--out cannot be made (under a file)", lambda: (
        run.parent.mkdir(parents=True, exist_ok=True), (run.parent / "f").write_text("x")),
        ["run", d, "--out", str(run.parent / "f" / "run"), *SETS], msg="cannot write")
    add("--out holds an earlier run", None, ["run", d, "--out", str(base_run), *SETS],
        msg="not empty", check=_untouched(base_run))
    add("--overwrite on a folder that is not a run", lambda: (
        run.mkdir(parents=True), (run / "thesis.tex").write_text("keep me")),
        go + ["--overwrite"], msg="refusing to clear",
        check=lambda dd, rr: None if (rr / "thesis.tex").is_file() else "user file deleted")
    # --- stops and resumes (process mode: a real signal) -----------------------------------
    add("Ctrl-C (SIGINT) mid-run", None, go, rc=130, msg="continue with", signal="SIGINT",
        check=_kept(3, "interrupted"))
    add("SIGTERM mid-run", None, go, rc=130, msg="continue with", signal="SIGTERM",
        check=_kept(3, "interrupted"))
    add("SIGKILL mid-run, then --resume", None, go, rc=0, signal="SIGKILL", after=5,
        then=["run", "--resume", r], check=_finished)
    add("--resume of a finished run", None, ["run", "--resume", str(base_run)],
        msg="already finished", check=_untouched(base_run))
    add("--resume of a folder that is not a run", lambda: run.mkdir(parents=True),
        ["run", "--resume", r], msg="not a neslam run folder")
    add("--resume with a corrupt checkpoint", lambda: (
        shutil.copytree(base_run, run), _set_status(run, "interrupted"),
        (run / "checkpoint.pt").write_bytes(b"garbage")), ["run", "--resume", r],
        msg="cannot read the checkpoint")
    add("--resume with DATA given too", None, ["run", d, "--resume", str(base_run)],
        msg="drop DATA")
    add("render a frame the run never tracked", None,
        ["render", str(base_run), "--frames", "99"], msg="was not tracked")
    add("mesh of a folder without a checkpoint", lambda: run.mkdir(parents=True),
        ["mesh", r], msg="no checkpoint")
    add("eval traj with a NaN pose", lambda: (data / "est.txt").write_text(
        "1600000000.0 nan 0 0 0 0 0 1\n"),
        ["eval", "traj", d + "/est.txt", d + "/groundtruth.txt"], msg="est.txt:")
    built = []
    for name, setup, a, kw in out:
        built.append((Case(name, *a, **kw), setup))
    return built


def _set_status(run: Path, status: str) -> None:
    info = json.loads((run / "run.json").read_text())
    info["status"] = status
    (run / "run.json").write_text(json.dumps(info))


def base_room(out: Path) -> Path:
    from neslam.data.synth import generate

    room = out / "room"
    if not (room / "rgb.txt").is_file():
        generate(room, n_frames=8, width=80, height=60, seed=0, noise="default",
                 photo_dir=None, progress=False, overwrite=True)
    return room


def base_run(out: Path, room: Path) -> Path:
    run = out / "base_run"
    if not (run / "checkpoint.pt").is_file():
        from neslam.cli import main

        assert main(["run", str(room), "--out", str(run), "--overwrite", *SETS]) == 0
    return run


def _wait_frames(run: Path, n: int, proc, timeout: float = 120) -> None:
    t = time.time()
    while time.time() - t < timeout and proc.poll() is None:
        p = run / "trajectory.txt"
        if p.is_file() and len(_lines(p)) >= n:
            return
        time.sleep(0.02)


def run_case(case: Case, data: Path, run: Path, in_process: bool) -> dict:
    """Run one case; its record: exit code, traceback seen, error line, problems."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "neslam.cli"]
    existed = run.exists()
    t = time.time()
    if in_process:
        import contextlib
        import io

        from neslam.cli import main

        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = main([str(a) for a in case.args])
            if case.then:
                rc = main([str(a) for a in case.then])
        stderr = err.getvalue()
    else:
        proc = subprocess.Popen(cmd + [str(a) for a in case.args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
        if case.signal:
            _wait_frames(run, case.after, proc)
            if proc.poll() is None:
                proc.send_signal(getattr(signal, case.signal))
        _, stderr = proc.communicate()
        rc = proc.returncode
        if case.signal == "SIGKILL" and rc == -9:
            rc = None  # the kill's own exit; the resume below decides
        if case.then:
            p2 = subprocess.run(cmd + [str(a) for a in case.then], capture_output=True,
                                text=True, env=env, cwd=REPO)
            rc, stderr = p2.returncode, stderr + p2.stderr
    # the error (the pre-flight check lists its files on the lines below it), not progress bars
    lines = [x.strip() for x in stderr.splitlines()
             if (x.startswith("neslam ") or x.startswith("  ")) and "%|" not in x]
    problems = []
    if rc != case.rc:
        problems.append(f"exit {rc}, expected {case.rc}")
    traceback = "Traceback (most recent call last)" in stderr
    if traceback:
        problems.append("traceback")
    if case.msg and not any(case.msg in x for x in lines):
        problems.append(f"no error line with '{case.msg}'")
    if rc not in (0, 130) and not existed and run.exists():
        problems.append(f"a refused run left {run} behind")
    if case.check is not None:
        try:
            p = case.check(data, run)
        except (OSError, ValueError, KeyError) as e:
            p = f"check failed: {type(e).__name__}: {e}"
        if p:
            problems.append(p)
    # what the user reads: the line with the expected words (the pre-flight check's own line
    # for its file), else the first error line
    hit = next((x for x in lines if case.msg and case.msg in x), lines[0] if lines else "")
    if not hit and rc == 0 and not problems:
        hit = "(runs to the end: status finished, every frame in trajectory.txt)"
    return {"case": case.name, "rc": rc, "traceback": traceback, "message": hit,
            "problems": problems,
            "seconds": round(time.time() - t, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("runs/bad_input"))
    ap.add_argument("--only", help="run the cases whose name contains this")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    a.out.mkdir(parents=True, exist_ok=True)
    room = base_room(a.out)
    finished = base_run(a.out, room)
    work = a.out / "cases"
    shutil.rmtree(work, ignore_errors=True)
    n = len(cases(work / "d", work / "r", finished))
    results = []
    for k in range(n):
        data, run = work / f"{k:02d}" / "data", work / f"{k:02d}" / "run"
        shutil.copytree(room, data)
        case, setup = cases(data, run, finished)[k]
        if a.only and a.only not in case.name:
            continue
        if case.name.startswith("--device cuda"):
            import torch

            if torch.cuda.is_available():
                continue
        if setup is not None:
            setup()
        res = run_case(case, data, run, in_process=False)
        results.append(res)
        print(f"{'ok  ' if not res['problems'] else 'FAIL'} {case.name}: rc {res['rc']}, "
              f"{res['message'][:110]} {res['problems'] or ''}", flush=True)
    bad = [r for r in results if r["problems"]]
    (a.out / "results.json").write_text(json.dumps(results, indent=2))
    md = [f"{len(results)} cases, {sum(r['traceback'] for r in results)} tracebacks, "
          f"{len(bad)} failing", "", "| case | exit | what the user reads |", "|---|---|---|"]
    for r in results:
        msg = r["message"].replace("|", "\\|")
        for root in (str(work.resolve()), str(work), str(a.out)):
            msg = re.sub(re.escape(root) + r"/\d\d/", "…/", msg).replace(root, "…")
        msg = msg if len(msg) <= 150 else msg[:149] + "…"
        flag = f" **{r['problems']}**" if r["problems"] else ""
        md.append(f"| {r['case']} | {r['rc']} | {msg}{flag} |")
    (a.out / "results.md").write_text("\n".join(md) + "\n")
    print("\n".join(md[:1]))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
