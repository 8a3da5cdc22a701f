"""``neslam bench [--config BENCH.yaml] --out DIR [--seeds 0,1,2] [--workers N]
[--scheduler ADDR]``."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None,
                   help="benchmark YAML (default: the shipped neslam/configs/bench.yaml)")
    p.add_argument("--out", default="runs/bench", help="output folder")
    p.add_argument("--datasets", nargs="*", help="only these dataset names")
    p.add_argument("--methods", nargs="*", help="only these method names")
    p.add_argument("--repeats", type=int, help="timing repeats per row (overrides the config)")
    p.add_argument("--device", help="device for the neural system (cpu, cuda)")
    p.add_argument("--seeds", metavar="0,1,2",
                   help="run every (dataset, method) pair once per seed and add a mean ± std "
                        "table (overrides the config's seeds / seed)")
    p.add_argument("--workers", type=int, default=0, metavar="N",
                   help="run each (dataset, method, seed) as a task on a local Dask cluster of "
                        "N one-thread worker processes (default 0: serially in this process; "
                        "needs dask[distributed])")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="send the runs to this Dask scheduler's workers (e.g. "
                        "tcp://host:8786) instead of starting a local cluster")


def main(args) -> int:
    quiet = getattr(args, "quiet", 0)  # neslam -q / the command's own -q
    from neslam.bench.config import load_bench_config, seeds_from_text
    from neslam.bench.report import markdown_table, write_report
    from neslam.bench.suite import run_suite
    from neslam.errors import ConfigError
    from neslam.resources import config_path

    cfg = load_bench_config(args.config or config_path("bench.yaml"))
    if args.repeats is not None:
        if args.repeats < 1:
            raise ConfigError("--repeats", f"must be >= 1, got {args.repeats}")
        cfg.repeats = args.repeats
    if args.device:
        cfg.device = args.device
    if args.seeds is not None:
        cfg.seeds = seeds_from_text(args.seeds)
    for flag, names, known in (("--datasets", args.datasets, [d.name for d in cfg.datasets]),
                               ("--methods", args.methods, [m.name for m in cfg.methods])):
        bad = sorted(set(names or []) - set(known))
        if bad:
            raise ConfigError(flag, f"unknown name(s) {bad}; known: {known}")
    if args.workers < 0:
        raise ConfigError("--workers", f"must be >= 0, got {args.workers}")
    if args.workers or args.scheduler:
        from neslam.bench.distributed import run_suite_distributed

        result = run_suite_distributed(cfg, args.out, workers=args.workers,
                                       scheduler=args.scheduler, progress=not quiet,
                                       only_datasets=args.datasets, only_methods=args.methods)
    else:
        result = run_suite(cfg, args.out, progress=not quiet,
                           only_datasets=args.datasets, only_methods=args.methods)
    paths = write_report(result, Path(args.out))
    print(markdown_table(result["rows"]))
    print(f"wrote {paths['md']} and {paths['json']}")
    return 0
