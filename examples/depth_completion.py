"""The depth completion network alone: complete and denoise one noisy synthetic view.

Renders a held-out synthetic room view, corrupts it with the Kinect-like sensor model, runs
the shipped network (no download), prints its error against the raw input and a
nearest-pixel hole fill, and writes colour-mapped D and S images.
Runs offline in a few seconds:  python examples/depth_completion.py
"""

import os
from pathlib import Path

import numpy as np
from scipy import ndimage

from neslam.data.synth import NOISE_PRESETS, add_depth_noise
from neslam.nets import LearnedDepthPrior
from neslam.nets.depth_data import render_scene
from neslam.nets.depth_prior import write_prior_images


def main() -> None:
    out = Path(os.environ.get("NESLAM_EXAMPLE_OUT", "runs/examples")) / "depth_completion"
    color, clean = render_scene(seed=990, n_views=1)  # a room no training scene used
    color, clean = color[0], clean[0]
    noisy = add_depth_noise(clean, np.random.default_rng(0), NOISE_PRESETS["heavy"])

    prior = LearnedDepthPrior()  # DepthCompletionNet.from_pretrained() inside
    D, S = prior.predict(color, noisy)

    measured, missing = noisy > 0, (noisy == 0) & (clean > 0)
    _, (iy, ix) = ndimage.distance_transform_edt(~measured, return_indices=True)
    nearest = noisy[iy, ix]

    def mae(pred, m):
        return 100 * np.abs(pred - clean)[m].mean()

    print(f"{100 * missing.mean():.1f}% of the input depth is missing ('heavy' noise)")
    print(f"measured pixels: raw {mae(noisy, measured):.2f} cm -> network "
          f"{mae(D, measured):.2f} cm")
    print(f"missing pixels:  nearest fill {mae(nearest, missing):.2f} cm -> network "
          f"{mae(D, missing):.2f} cm")
    inside = np.abs(D - clean) < S
    print(f"|D - D_gt| < S on {100 * inside[clean > 0].mean():.0f}% of pixels (68% if calibrated)")
    paths = write_prior_images(out, 0, D, S)
    print("wrote", ", ".join(str(p) for p in paths))


if __name__ == "__main__":
    main()
