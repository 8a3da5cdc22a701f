"""``neslam config show``: every knob of the SLAM config with its value, range or choices, unit
and one line of help, from the config's own field metadata (``neslam.knobs.knob``)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="config_command", required=True)
    s = sub.add_parser("show", help="print every knob", description="print every knob")
    what = s.add_mutually_exclusive_group()
    what.add_argument("--preset", help="a shipped preset: tum, replica, scannet, synthetic")
    what.add_argument("--config", help="a YAML config file")
    from neslam.slam.config import SYSTEMS

    s.add_argument("--system", choices=SYSTEMS, help="a system preset laid over it")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    s.add_argument("--markdown", action="store_true", help="a Markdown table (the README's)")


def valid_range(meta: dict) -> str:
    """``[lo, hi]`` / ``(lo, hi]`` / ``a | b | c`` of a knob, or ``""``."""
    if meta.get("choices") is not None:
        return " | ".join(str(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is None and hi is None:
        return ""
    def fmt(v, none: str) -> str:
        return none if v is None else (v if isinstance(v, str) else f"{v:g}")

    return f"{'(' if meta.get('lo_open') else '['}{fmt(lo, '-inf')}, {fmt(hi, 'inf')}]"


def rows(cfg) -> list[tuple[str, str, str, str, str]]:
    """``(name, value, range, unit, help)`` of every knob of ``cfg``."""
    from neslam.slam.config import iter_knobs

    return [(name, repr(value) if isinstance(value, str) else str(value), valid_range(meta),
             meta.get("unit", ""), meta["help"]) for name, value, meta, _ in iter_knobs(cfg)]


def markdown(cfg) -> str:
    lines = ["| knob | default | range | unit | what it does |", "|---|---|---|---|---|"]
    for name, value, rng, unit, help_ in rows(cfg):
        cells = [f"`{name}`", value, rng, unit, help_]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    from neslam.resources import config_path
    from neslam.slam.config import load_config

    path = config_path("slam", f"{args.preset}.yaml") if args.preset else args.config
    cfg = load_config(path, args.overrides, system=args.system)
    if args.markdown:
        print(markdown(cfg))
        return 0
    table = rows(cfg)
    w = [max(len(r[k]) for r in table) for k in range(3)]
    for name, value, rng, unit, help_ in table:
        print(f"{name:<{w[0]}}  {value:<{w[1]}}  {rng:<{w[2]}}  {unit:<3}  {help_}")
    return 0
