"""The ``neslam`` command line.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``main(args) -> int``; this file only wires them, so importing the CLI stays cheap.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from neslam.errors import NeslamError

# name -> (module, help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("neslam.demo", "run the demo on a synthetic room it generates"),
    "synth": ("neslam.data.synth.cli", "generate a synthetic RGB-D room in TUM layout"),
    "eval": ("neslam.eval.cli", "trajectory / mesh metrics"),
    "baseline": ("neslam.bench.baseline_cli",
                 "run a classical baseline (orb, odometry, colmap, tsdf)"),
    "bench": ("neslam.bench.cli", "run methods x datasets and write results tables"),
    "run": ("neslam.slam.cli", "run neural SLAM on an RGB-D sequence"),
    "render": ("neslam.slam.render_cli", "render colour, depth and uncertainty from a run's map"),
    "mesh": ("neslam.slam.mesh_cli", "extract a run's mesh again (any voxel size)"),
    "report": ("neslam.slam.report", "write a run folder's report.html (offline, one file)"),
    "view": ("neslam.slam.view_cli", "show a run in the web viewer (needs neslam[viewer])"),
    "train": ("neslam.train_cli", "train a network shipped with neslam"),
    "config": ("neslam.slam.config_cli", "show every config knob: value, range, unit, help"),
}


def add_module_commands(sub, table: dict[str, tuple[str, str]], main_key: str) -> None:
    """One sub-parser per ``name -> (module, help)``; ``args.<main_key>`` is its ``main``.

    A command whose module is not part of this build is simply not offered; any other
    import error is a bug and propagates.
    """
    for name, (module, help_) in table.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name and module.startswith(e.name):
                continue
            raise
        p = sub.add_parser(name, help=help_, description=help_)
        add_verbosity(p, argparse.SUPPRESS)  # after the command too, without resetting it
        mod.add_arguments(p)
        p.set_defaults(**{main_key: mod.main})


def add_verbosity(p: argparse.ArgumentParser, default) -> None:
    p.add_argument("-v", "--verbose", action="count", default=default,
                   help="more messages on stderr (-v notes, -vv debug)")
    p.add_argument("-q", "--quiet", action="count", default=default,
                   help="errors only, no progress bars")


def build_parser() -> argparse.ArgumentParser:
    from neslam import __version__

    parser = argparse.ArgumentParser(prog="neslam", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"neslam {__version__}")
    add_verbosity(parser, 0)
    add_module_commands(parser.add_subparsers(dest="command", required=True), SUBCOMMANDS,
                        "_main")
    return parser


def main(argv: list[str] | None = None) -> int:
    from neslam.logs import configure

    args = build_parser().parse_args(argv)
    args.argv = ["neslam", *(sys.argv[1:] if argv is None else argv)]  # for run logs
    configure(args.verbose - args.quiet)
    try:
        return int(args._main(args) or 0)
    except NeslamError as e:
        print(f"neslam {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"neslam {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head`: not a fault
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
