"""A web viewer of a run (viser, nerfstudio's viewer library): live during ``neslam run
--viewer`` and afterwards with ``neslam view RUN``.

The scene holds the camera path (red; ground truth in grey where the dataset has it), a
frustum per keyframe with its image, the current frame's frustum and image, and the map: the
keyframes' depth back-projected at their estimated poses while the run goes, the mesh once it
exists. The viewer only reads poses and frames, so a run with it gives the same result as one
without.
"""

from __future__ import annotations

import logging

import numpy as np

from neslam.errors import ConfigError

log = logging.getLogger("neslam")

PATH_RGB = (230, 30, 30)
GT_RGB = (150, 150, 150)
POINT_STEP = 6  # every 6th pixel of a keyframe in each direction goes into the point map
THUMB = 160  # image width sent with a frustum


def _viser():
    try:
        import viser
    except ImportError as e:  # one clear line, not a traceback
        raise ConfigError("viewer", "needs viser: pip install 'neslam[viewer]'") from e
    return viser


def _wxyz_position(T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """viser's frame of an OpenCV camera-to-world pose: quaternion (w, x, y, z), position."""
    import torch

    from neslam.geometry import matrix_to_quat_xyzw

    T = np.asarray(T_wc, dtype=np.float64)
    q = matrix_to_quat_xyzw(torch.from_numpy(T[:3, :3])).numpy()
    return q[[3, 0, 1, 2]], T[:3, 3]


def _thumb(color: np.ndarray) -> np.ndarray:
    """``(h, THUMB, 3)`` uint8 of a float RGB image in [0, 1]."""
    import cv2

    img = np.clip(np.asarray(color, dtype=np.float32) * 255.0, 0, 255).astype(np.uint8)
    h, w = img.shape[:2]
    return cv2.resize(img, (THUMB, max(1, round(h * THUMB / w))), interpolation=cv2.INTER_AREA)


def keyframe_points(pose: np.ndarray, depth: np.ndarray, color: np.ndarray, intrinsics,
                    step: int = POINT_STEP) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(M, 3)`` and uint8 colours ``(M, 3)`` of every ``step``-th pixel with
    depth of a frame at ``pose`` (no randomness: the viewer draws nothing from the run's
    generators)."""
    import torch

    from neslam.geometry import depth_to_world_points

    d = torch.as_tensor(np.asarray(depth, dtype=np.float32))
    T = torch.as_tensor(np.asarray(pose), dtype=torch.float32)
    pts = depth_to_world_points(d[None, None], intrinsics.matrix_tensor(), T[None])[0]
    pts = pts.view(*d.shape, 3)[::step, ::step].reshape(-1, 3)
    keep = d[::step, ::step].reshape(-1) > 0
    world = pts[keep].numpy()
    rgb = np.asarray(color, dtype=np.float32)[::step, ::step].reshape(-1, 3)[keep.numpy()]
    return world.astype(np.float32), np.clip(rgb * 255, 0, 255).astype(np.uint8)


class RunViewer:
    """A viser server showing one run; ``port`` is the first one tried (the next free one is
    taken where it is busy: :attr:`url` says which)."""

    def __init__(self, intrinsics, port: int = 8080, host: str = "127.0.0.1"):
        viser = _viser()
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.intrinsics = intrinsics
        self.url = f"http://{host}:{self.server.get_port()}"
        self.server.scene.set_up_direction("-y")  # OpenCV cameras: y points down
        self._fov = 2.0 * np.arctan(0.5 * intrinsics.height / intrinsics.fy)
        self._aspect = intrinsics.width / intrinsics.height
        self._keyframes: set[int] = set()
        self._points: list[np.ndarray] = []
        self._colors: list[np.ndarray] = []
        self._path_len = 0
        self._framed = False

    # --- scene parts --------------------------------------------------------------------
    def _frustum(self, name: str, T_wc, image=None, color=(20, 20, 20), scale=0.1) -> None:
        wxyz, pos = _wxyz_position(T_wc)
        self.server.scene.add_camera_frustum(
            name, fov=float(self._fov), aspect=float(self._aspect), scale=scale, color=color,
            image=image, wxyz=wxyz, position=pos, thickness=0.005)

    def _line(self, name: str, poses: np.ndarray, rgb) -> None:
        p = np.asarray(poses, dtype=np.float32)[:, :3, 3]
        if len(p) < 2:
            return
        seg = np.stack([p[:-1], p[1:]], 1)
        self.server.scene.add_line_segments(name, seg, rgb, thickness=0.01)

    def _look(self, poses: np.ndarray) -> None:
        """Point the initial camera at the run from behind and above its first frame."""
        p = np.asarray(poses, dtype=np.float64)
        centre = p[:, :3, 3].mean(0) + p[0, :3, 2] * 1.5
        eye = p[0, :3, 3] - p[0, :3, 2] * 2.0 - p[0, :3, 1] * 1.5
        self.server.initial_camera.position = tuple(float(v) for v in eye)
        self.server.initial_camera.look_at = tuple(float(v) for v in centre)

    def show_path(self, poses: np.ndarray, gt: np.ndarray | None = None) -> None:
        """The estimated camera path ``(N, 4, 4)`` and, where given, the ground truth."""
        poses = np.asarray(poses)
        if len(poses) and not self._framed:
            self._look(poses)
            self._framed = True
        self._line("/path/estimate", poses, PATH_RGB)
        if gt is not None:
            ok = np.isfinite(np.asarray(gt)).all(axis=(1, 2))
            self._line("/path/ground_truth", np.asarray(gt)[ok], GT_RGB)
        self._path_len = len(poses)

    def add_keyframe(self, index: int, T_wc, color, depth) -> None:
        """Keyframe ``index``: its frustum with its image, its depth into the point map."""
        if index in self._keyframes:
            return
        self._keyframes.add(index)
        self._frustum(f"/keyframes/{index:06d}", T_wc, _thumb(color), scale=0.06)
        pts, rgb = keyframe_points(T_wc, depth, color, self.intrinsics)
        self._points.append(pts)
        self._colors.append(rgb)
        self.server.scene.add_point_cloud("/map/points", np.concatenate(self._points),
                                          np.concatenate(self._colors), point_size=0.015)

    def show_current(self, T_wc, color) -> None:
        """The frame being tracked, in red, with its image."""
        self._frustum("/current", T_wc, _thumb(color), color=PATH_RGB, scale=0.12)

    def show_mesh(self, mesh) -> None:
        """The map's mesh (vertex colours as extracted); the point map is hidden beneath."""
        if mesh is None or len(mesh.faces) == 0:
            return
        self.server.scene.add_mesh_trimesh("/map/mesh", mesh)
        if self._points:
            self.server.scene.add_point_cloud("/map/points", np.zeros((0, 3), np.float32),
                                              np.zeros((0, 3), np.uint8), visible=False)

    def close(self) -> None:
        self.server.stop()


class LiveViewer:
    """The hook of ``neslam run --viewer``: :meth:`frame` after each tracked frame shows the
    path, the current frame and every new keyframe; :meth:`finish` adds the mesh."""

    def __init__(self, intrinsics, port: int = 8080, gt: np.ndarray | None = None,
                 every: int = 1):
        self.view = RunViewer(intrinsics, port)
        self.gt, self.every = gt, max(1, int(every))
        print(f"neslam viewer: {self.view.url}", flush=True)

    def frame(self, slam, i: int, frame) -> None:
        st = slam.state
        if not st.poses or i % self.every:
            return
        poses = np.stack([p.numpy() for p in st.poses])
        self.view.show_path(poses, self.gt)
        self.view.show_current(poses[-1], frame.color)
        for kf in list(st.keyframes):
            if kf.index not in self.view._keyframes:
                self.view.add_keyframe(kf.index, kf.pose.detach().cpu().numpy(),
                                       kf.color.cpu().numpy(), kf.depth.cpu().numpy())

    def finish(self, mesh) -> None:
        self.view.show_mesh(mesh)


def view_run(root, port: int = 8080) -> RunViewer:
    """A :class:`RunViewer` serving the finished (or stopped) run in folder ``root`` from its
    checkpoint and mesh; the caller keeps it alive and closes it."""
    from pathlib import Path

    import trimesh

    from neslam.slam.checkpoint import SavedRun

    run = SavedRun(root)
    view = RunViewer(run.intrinsics, port)
    st = run.state
    view.show_path(np.stack([p.numpy() for p in st.poses]), _gt_of(run))
    for kf in st.keyframes:
        view.add_keyframe(kf.index, kf.pose.detach().cpu().numpy(), kf.color.cpu().numpy(),
                          kf.depth.cpu().numpy())
    mesh_file = Path(root) / "mesh.ply"
    if mesh_file.is_file():
        view.show_mesh(trimesh.load(mesh_file, process=False))
    return view


def _gt_of(run) -> np.ndarray | None:
    """Ground-truth poses of the run's tracked frames, where its dataset is still there and
    has them (the first estimated pose is the ground truth's, so no alignment is needed)."""
    from neslam.slam.system import reopen_dataset

    try:
        gt = reopen_dataset(run.dataset).gt_poses()
    except Exception as e:  # a moved or deleted dataset: the run is still worth a look
        log.info(f"viewer: no ground truth ({e})")
        return None
    idx = [i for i in run.state.indices if i < len(gt)]
    return gt[idx] if idx else None
