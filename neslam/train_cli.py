"""``neslam train WHAT``: the training scripts behind every weight file neslam ships."""

from __future__ import annotations

import argparse

# what -> module exposing add_arguments(parser) / main(args)
TRAINERS: dict[str, tuple[str, str]] = {
    "decoders": ("neslam.field.pretrain", "pretrain the geometry decoders on procedural SDFs"),
    "depth": ("neslam.nets.train_depth", "train the depth completion network"),
    "keypoints": ("neslam.nets.train_keypoints", "train the keypoint network"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from neslam.cli import add_module_commands

    add_module_commands(parser.add_subparsers(dest="what", required=True), TRAINERS,
                        "_train_main")


def main(args: argparse.Namespace) -> int:
    return int(args._train_main(args) or 0)
