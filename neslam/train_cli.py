"""``neslam train WHAT``: the training scripts behind every weight file neslam ships."""

from __future__ import annotations

import argparse
import importlib

# what -> module exposing add_arguments(parser) / main(args)
TRAINERS: dict[str, tuple[str, str]] = {
    "decoders": ("neslam.field.pretrain", "pretrain the geometry decoders on procedural SDFs"),
    "depth": ("neslam.nets.train_depth", "train the depth completion network"),
    "keypoints": ("neslam.nets.train_keypoints", "train the keypoint network"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", required=True)
    for name, (module, help_) in TRAINERS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name and module.startswith(e.name):
                continue  # that network is not part of this build yet
            raise
        p = sub.add_parser(name, help=help_, description=help_)
        mod.add_arguments(p)
        p.set_defaults(_train_main=mod.main)


def main(args: argparse.Namespace) -> int:
    return int(args._train_main(args) or 0)
