"""The bad-input cases of benchmarks/bad_input.py, in-process: each exits with its code and
one error line naming what is wrong, and loses nothing done before the fault (the signal
cases run as real processes in tests/slam/test_durable_runs.py)."""

import importlib.util
import shutil
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bad_input.py"
spec = importlib.util.spec_from_file_location("bad_input", BENCH)
bad_input = importlib.util.module_from_spec(spec)
sys.modules["bad_input"] = bad_input  # its dataclass looks its module up
spec.loader.exec_module(bad_input)

NAMES = [c.name for c, _ in bad_input.cases(Path("d"), Path("r"), Path("b"))]


def test_there_are_at_least_30_cases():
    assert len(NAMES) >= 30


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    out = tmp_path_factory.mktemp("bad_input")
    room = bad_input.base_room(out)
    return room, bad_input.base_run(out, room)


@pytest.mark.parametrize("k", range(len(NAMES)), ids=NAMES)
def test_bad_input_case(k, base, tmp_path):
    import torch

    room, finished = base
    data, run = tmp_path / "data", tmp_path / "run"
    shutil.copytree(room, data)
    case, setup = bad_input.cases(data, run, finished)[k]
    if case.signal:
        pytest.skip("a real signal: tests/slam/test_durable_runs.py")
    if "cuda" in case.name and torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    if setup is not None:
        setup()
    res = bad_input.run_case(case, data, run, in_process=True)
    assert not res["problems"], res
