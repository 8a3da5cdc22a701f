"""``neslam synth OUT``: write a synthetic RGB-D room sequence in TUM layout."""

from __future__ import annotations

import argparse
import json

from neslam.data.synth.noise import NOISE_PRESETS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="output folder (must be absent or empty)")
    parser.add_argument("--frames", type=int, default=100, help="number of frames (30 fps)")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", default="default",
                        help=f"depth noise preset: {', '.join(NOISE_PRESETS)}")
    parser.add_argument("--noise-scale", type=float, default=1.0,
                        help="multiplies the preset's depth noise std")
    parser.add_argument("--scene", default="room")
    parser.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT")
    parser.add_argument("--no-photos", action="store_true",
                        help="procedural textures only (ignore the TUM sample photos)")


def main(args: argparse.Namespace) -> int:
    quiet = getattr(args, "quiet", 0)  # neslam -q / the command's own -q
    from neslam.data.synth.generator import generate

    out = generate(args.out, n_frames=args.frames, width=args.width, height=args.height,
                   seed=args.seed, noise=args.noise, scene=args.scene,
                   noise_scale=args.noise_scale, overwrite=args.overwrite,
                   photo_dir=None if args.no_photos else "auto", progress=not quiet)
    meta = json.loads((out / "meta.json").read_text())
    t = meta["timings"]
    print(f"wrote {meta['n_frames']} frames {meta['width']}x{meta['height']} to {out} "
          f"in {t['total_s']:.1f} s ({t['per_frame_ms']:.0f} ms/frame, "
          f"textures: {meta['textures']['source']}, rays: {meta['ray_backend']})")
    return 0
