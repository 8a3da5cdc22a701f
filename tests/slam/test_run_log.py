"""Logging: -v / -q on stderr, and the log.txt every run writes."""

import logging

from neslam.cli import main


def test_every_run_writes_its_log_with_command_machine_config_and_warnings(
        tiny_room, fast_overrides, tmp_path, capsys):
    sets = [x for s in fast_overrides for x in ("--set", s)]
    run = tmp_path / "run"
    # no decoder weights: a warning, and the decoders are learned online
    rc = main(["-q", "run", str(tiny_room), "--out", str(run), "--max-frames", "3", *sets,
               "--set", f"decoder_weights={tmp_path / 'none.pt'}"])
    assert rc == 0
    log = (run / "log.txt").read_text()
    assert "command: " in log and "--max-frames 3" in log
    assert "packages: numpy" in log and "torch 2" in log and "machine: " in log
    assert "config:" in log and "  mapping:" in log
    assert "WARNING" in log and "trained online instead" in log
    err = capsys.readouterr().err
    assert "neslam run" not in err.replace("neslam run:", "")  # -q: no progress bar
    assert "trained online instead" not in err  # -q: warnings stay in the log


def test_verbosity_sets_the_stderr_level(capsys):
    from neslam.logs import configure

    log = logging.getLogger("neslam.test")
    configure(1)
    log.info("a note")
    configure(0)
    log.info("hidden note")
    log.warning("a warning")
    configure(-1)
    log.warning("hidden warning")
    configure(0)
    err = capsys.readouterr().err
    assert "neslam: INFO: a note" in err and "neslam: WARNING: a warning" in err
    assert "hidden" not in err


def test_verbose_flag_is_taken_after_the_command_too():
    from neslam.cli import build_parser

    args = build_parser().parse_args(["run", "data", "-vv"])
    assert args.verbose == 2 and args.quiet == 0
    args = build_parser().parse_args(["-q", "run", "data"])
    assert args.quiet == 1
