"""``neslam mesh RUN``: the mesh of a run's map extracted again, at any voxel size."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder (with checkpoint.pt)")
    p.add_argument("--voxel", type=float, help="marching-cubes voxel in metres (default: the "
                                               "run's mesh.voxel)")
    p.add_argument("--out", help="PLY file (default RUN/mesh_<voxel>.ply)")
    p.add_argument("--device", default="cpu")


def main(args: argparse.Namespace) -> int:
    from neslam.errors import ConfigError
    from neslam.io_utils import atomic_write_bytes
    from neslam.slam.checkpoint import SavedRun
    from neslam.slam.mesh import mesh_from_config
    from neslam.slam.system import check_device

    check_device(args.device)
    run = SavedRun(args.run, args.device)
    voxel = run.cfg.mesh.voxel if args.voxel is None else args.voxel
    if not 1e-3 <= voxel <= 10:
        raise ConfigError("voxel", f"must be in [0.001, 10] metres, got {voxel}")
    out = Path(args.out) if args.out else run.root / f"mesh_{voxel:.3f}.ply"
    mesh = mesh_from_config(run.field, run.state.keyframes, run.cfg, voxel, state=run.state)
    atomic_write_bytes(out, mesh.export(file_type="ply"))
    print(f"{out}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces (voxel {voxel} m)")
    return 0
