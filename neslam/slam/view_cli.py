"""``neslam view RUN``: a finished or stopped run in the web viewer (viser), from its
checkpoint and mesh."""

from __future__ import annotations

import argparse
import time


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder (with checkpoint.pt)")
    p.add_argument("--port", type=int, default=8080,
                   help="first port tried (the next free one is taken)")
    p.add_argument("--seconds", type=float, default=0.0,
                   help="serve this long, then exit (default: until Ctrl-C)")


def main(args: argparse.Namespace) -> int:
    from neslam.slam.viewer import view_run

    view = view_run(args.run, args.port)
    print(f"neslam view: {view.url}" + ("" if args.seconds > 0 else "  (Ctrl-C to close)"),
          flush=True)
    try:
        if args.seconds > 0:
            time.sleep(args.seconds)
        else:
            while True:
                time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
    return 0
