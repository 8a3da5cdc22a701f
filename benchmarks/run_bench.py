"""Run the full benchmark (configs/bench.yaml) into runs/bench and print the table.

    .venv/bin/python benchmarks/run_bench.py [--out runs/bench] [--config configs/bench.yaml]
        [--datasets synth_room ...] [--methods orb odometry ...] [--threads 1]

Same as ``neslam bench``; this script also pins torch to ``--threads`` intra-op threads (the
trackers' small tensor ops are much slower with 2+ threads on a busy machine) and records
the versions of the libraries whose numbers are in the table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(REPO / "configs" / "bench.yaml"))
    p.add_argument("--out", default=str(REPO / "runs" / "bench"))
    p.add_argument("--datasets", nargs="*")
    p.add_argument("--methods", nargs="*")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--merge", nargs="+", metavar="DIR",
                   help="only merge the results.json of these earlier runs into --out "
                        "(later folders win per dataset/method row)")
    args = p.parse_args(argv)
    if args.merge:
        import json

        from neslam.bench.report import markdown_table, merge_results, write_report

        runs = [json.loads((Path(d) / "results.json").read_text()) for d in args.merge]
        merged = merge_results(runs)
        paths = write_report(merged, args.out)
        print(markdown_table(merged["rows"]))
        print(f"wrote {paths['md']}")
        return 0

    import cv2
    import pycolmap
    import torch

    from neslam.bench import load_bench_config, run_suite, write_report
    from neslam.bench.report import markdown_table

    torch.set_num_threads(args.threads)
    cfg = load_bench_config(args.config)
    result = run_suite(cfg, args.out, progress=not args.quiet, only_datasets=args.datasets,
                       only_methods=args.methods)
    result["meta"].update(torch=torch.__version__, opencv=cv2.__version__,
                          pycolmap=pycolmap.__version__, torch_threads=args.threads)
    paths = write_report(result, args.out)
    print(markdown_table(result["rows"]))
    print(f"wrote {paths['md']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
