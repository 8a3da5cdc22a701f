"""``report.html``: one self-contained, offline page of a run folder (``neslam report RUN``).

It holds the metrics table, the trajectory against ground truth (top and side views), ATE over
time and RPE, the map's renders beside the input frames with their depth and uncertainty, and
the mesh in an interactive 3D view (a small inline WebGL viewer: drag to turn, wheel to zoom),
opening as the first camera saw it. Every image is inlined (base64), so the file opens anywhere
without a server or a network; the plots are also written as PNGs into ``RUN/plots/``. A run
without ground truth says so and shows the rest.
"""

from __future__ import annotations

import argparse
import base64
import html
import json
from pathlib import Path

import numpy as np

from neslam.io_utils import atomic_write_bytes, atomic_write_text

MAX_FACES = 60_000  # the inline mesh: enough to look at, small enough to open anywhere


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


def _img(data: bytes, alt: str, cls: str = "") -> str:
    return f'<img class="{cls}" alt="{html.escape(alt)}" src="data:image/png;base64,{_b64(data)}">'


def _open_frames(info: dict):
    """The run's dataset, reopened from run.json (None where it is gone)."""
    from neslam.errors import NeslamError
    from neslam.slam.system import reopen_dataset

    try:
        return reopen_dataset(info.get("dataset") or {})
    except (NeslamError, OSError):
        return None


def trajectory_section(root: Path, dataset, plots: Path) -> tuple[str, list]:
    """HTML of the trajectory plots; the PNGs written into ``plots``."""
    from neslam.data.trajectory import read_tum_trajectory
    from neslam.eval.plots import error_over_time, trajectory_views
    from neslam.eval.trajectory import align_trajectory, associate, relative_errors, rpe_pairs

    path = root / "trajectory.txt"
    if not path.is_file():
        return "<p>No trajectory in this run folder.</p>", []
    stamps, est = read_tum_trajectory(path)
    gt = None
    note = ""
    if dataset is None:
        note = "The run's dataset is not where run.json says: no ground truth to compare with."
    else:
        g = dataset.gt_poses()
        keep = np.isfinite(g.reshape(len(g), -1)).all(1)
        i_gt, i_est = associate(dataset.timestamps()[keep], stamps, 0.02)
        if len(i_gt) >= 3:
            gt, est, stamps = g[keep][i_gt], est[i_est], stamps[i_est]
        else:
            note = "This run's dataset has no ground-truth poses: the estimate is shown alone."
    written = []
    if gt is not None:
        aligned, _ = align_trajectory(gt, est)
        views = trajectory_views(aligned[:, :3, 3], gt[:, :3, 3])
        err = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1)
        delta = min(30, len(gt) - 1)
        pairs = rpe_pairs(len(gt), delta)
        trans, rot = relative_errors(gt, aligned, pairs)
        errors = error_over_time(stamps, err, (stamps[pairs[:, 1]], trans, rot))
        caption = (f"Estimate (SE(3)-aligned, orange) against ground truth (black); RPE over "
                   f"{delta} frames.")
    else:
        views = trajectory_views(est[:, :3, 3])
        errors = None
        caption = "Estimated camera path."
    out = [f'<p class="note">{html.escape(note)}</p>' if note else "",
           _img(views, "trajectory top and side views", "plot"), f"<p>{caption}</p>"]
    atomic_write_bytes(plots / "trajectory.png", views)
    written.append("trajectory.png")
    if errors is not None:
        out.append(_img(errors, "ATE over time and RPE", "plot"))
        atomic_write_bytes(plots / "errors.png", errors)
        written.append("errors.png")
    return "\n".join(out), written


def renders_section(root: Path, dataset) -> str:
    """The map's renders of a few frames beside the input frame and the depth prior."""
    from neslam.viz import encode_png

    rows = []
    for color in sorted((root / "renders").glob("frame_*_color.png")):
        i = int(color.name.split("_")[1])
        cells = []
        if dataset is not None and i < len(dataset):
            frame = dataset[i]
            rgb = (np.clip(frame.color, 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1]
            cells.append(("input colour", encode_png(np.ascontiguousarray(rgb))))
        for kind, label in (("color", "render: colour"), ("depth", "render: depth"),
                            ("std", "render: uncertainty")):
            p = root / "renders" / f"frame_{i:05d}_{kind}.png"
            if p.is_file():
                cells.append((label, p.read_bytes()))
        prior = root / "priors" / f"{i:06d}_depth.png"
        if prior.is_file():
            cells.append(("depth prior D", prior.read_bytes()))
        figs = "".join(f"<figure>{_img(b, lab, 'frame')}<figcaption>{lab}</figcaption></figure>"
                       for lab, b in cells)
        rows.append(f'<h3>frame {i}</h3><div class="row">{figs}</div>')
    return "\n".join(rows) or "<p>No renders in this run folder.</p>"


def metrics_table(metrics: dict) -> str:
    """The headline figures of metrics.json as an HTML table."""
    rows = [("status", metrics.get("status", "?"))]
    for block in ("trajectory", "image", "reconstruction", "mesh", "timing"):
        for k, v in (metrics.get(block) or {}).items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            rows.append((f"{block}.{k}", f"{v:.4g}" if isinstance(v, float) else str(v)))
    for k, v in (metrics.get("errors") or {}).items():
        rows.append((f"error: {k}", v))
    body = "".join(f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(str(v))}</td></tr>"
                   for k, v in rows)
    return f'<table class="metrics">{body}</table>'


def mesh_payload(path: Path, max_faces: int = MAX_FACES, seed: int = 0,
                 R_wc: np.ndarray | None = None) -> dict | None:
    """The mesh as base64 float32 positions, uint8 colours and uint32 faces (a random subset
    of ``max_faces`` faces for a large mesh), in the axes of camera rotation ``R_wc (3, 3)``
    where given, so that the viewer opens on that camera's view."""
    import trimesh

    if not path.is_file():
        return None
    mesh = trimesh.load(path, process=False)
    if not isinstance(mesh, trimesh.Trimesh) or not len(mesh.faces):
        return None
    faces = np.asarray(mesh.faces)
    n_all = len(faces)
    if n_all > max_faces:
        faces = faces[np.sort(np.random.default_rng(seed).choice(n_all, max_faces, False))]
    used, faces = np.unique(faces, return_inverse=True)
    verts = np.asarray(mesh.vertices)[used]
    if R_wc is not None:
        verts = verts @ np.asarray(R_wc)  # world -> camera axes: p_c = R^T p
    verts = verts.astype(np.float32)
    colors = np.full((len(verts), 3), 180, np.uint8)
    vc = getattr(mesh.visual, "vertex_colors", None)
    if vc is not None and len(vc) == len(mesh.vertices):
        colors = np.asarray(vc)[used, :3].astype(np.uint8)
    return {"positions": _b64(verts.tobytes()), "colors": _b64(colors.tobytes()),
            "faces": _b64(faces.reshape(-1).astype(np.uint32).tobytes()),
            "n_faces": int(len(faces.reshape(-1, 3))), "n_faces_all": int(n_all)}


def write_report(root: str | Path, out: str | Path | None = None) -> Path:
    """Write ``report.html`` (and ``plots/*.png``) of run folder ``root``; returns its path."""
    from neslam.errors import DataError

    root = Path(root)
    if not root.is_dir():
        raise DataError("run folder not found", root)
    out = Path(out) if out else root / "report.html"
    info = json.loads((root / "run.json").read_text()) if (root / "run.json").is_file() else {}
    metrics = (json.loads((root / "metrics.json").read_text())
               if (root / "metrics.json").is_file() else {})
    dataset = _open_frames(info)
    plots = root / "plots"
    traj_html, written = trajectory_section(root, dataset, plots)
    R0 = None
    if (root / "trajectory.txt").is_file():
        from neslam.data.trajectory import read_tum_trajectory

        R0 = read_tum_trajectory(root / "trajectory.txt")[1][0][:3, :3]
    mesh = mesh_payload(root / "mesh.ply", R_wc=R0)
    mesh_html = ('<canvas id="mesh" width="900" height="600"></canvas><p>Drag to turn, wheel to '
                 f'zoom; {mesh["n_faces"]} of {mesh["n_faces_all"]} faces.</p>' if mesh else
                 "<p>No mesh in this run folder.</p>")
    title = f"neslam run {root.name}"
    ds = (info.get("dataset") or {}).get("root", metrics.get("dataset", "?"))
    page = TEMPLATE.format(
        title=html.escape(title), dataset=html.escape(str(ds)),
        status=html.escape(str(info.get("status", metrics.get("status", "?")))),
        frames=html.escape(f"{info.get('frames_done', '?')} of {info.get('frames', '?')}"),
        metrics=metrics_table(metrics), trajectory=traj_html, renders=renders_section(
            root, dataset), mesh=mesh_html, n_plots=len(written),
        mesh_json=json.dumps(mesh) if mesh else "null", viewer=VIEWER_JS)
    atomic_write_text(out, page)
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder")
    p.add_argument("--out", help="HTML file (default RUN/report.html)")


def main(args: argparse.Namespace) -> int:
    path = write_report(args.run, args.out)
    print(f"{path} ({path.stat().st_size / 2**20:.1f} MB)")
    return 0


TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 1200px; color: #222; }}
table.metrics td {{ padding: 2px 12px; border-bottom: 1px solid #ddd; font-size: 14px; }}
img.plot {{ max-width: 100%; }} .row {{ display: flex; flex-wrap: wrap; gap: 8px; }}
figure {{ margin: 0; }} img.frame {{ width: 220px; image-rendering: pixelated; }}
figcaption {{ font-size: 12px; color: #555; }} .note {{ color: #a40; }}
canvas {{ border: 1px solid #ccc; cursor: grab; }}
</style></head>
<body data-plots="{n_plots}" data-mesh="pending">
<h1>{title}</h1>
<p>dataset {dataset}; status <b>{status}</b>; frames {frames}</p>
<h2>Metrics</h2>{metrics}
<h2>Trajectory</h2>{trajectory}
<h2>Renders from the map</h2>{renders}
<h2>Mesh</h2>{mesh}
<script>const MESH = {mesh_json};
{viewer}</script>
</body></html>
"""

VIEWER_JS = r"""
(function () {
  const canvas = document.getElementById("mesh");
  if (!MESH || !canvas) { document.body.dataset.mesh = "none"; return; }
  const gl = canvas.getContext("webgl", {preserveDrawingBuffer: true});
  if (!gl || !gl.getExtension("OES_element_index_uint")) {
    document.body.dataset.mesh = "no-webgl"; return;
  }
  const bytes = (s) => Uint8Array.from(atob(s), (c) => c.charCodeAt(0)).buffer;
  const pos = new Float32Array(bytes(MESH.positions));
  const col = new Uint8Array(bytes(MESH.colors));
  const idx = new Uint32Array(bytes(MESH.faces));
  const n = pos.length / 3, nrm = new Float32Array(pos.length);
  for (let f = 0; f < idx.length; f += 3) {  // area-weighted vertex normals
    const a = idx[f] * 3, b = idx[f + 1] * 3, c = idx[f + 2] * 3;
    const u = [pos[b] - pos[a], pos[b + 1] - pos[a + 1], pos[b + 2] - pos[a + 2]];
    const v = [pos[c] - pos[a], pos[c + 1] - pos[a + 1], pos[c + 2] - pos[a + 2]];
    const w = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
    for (const k of [a, b, c]) for (let j = 0; j < 3; j++) nrm[k + j] += w[j];
  }
  const lo = [1e9, 1e9, 1e9], hi = [-1e9, -1e9, -1e9];
  for (let i = 0; i < n; i++) for (let j = 0; j < 3; j++) {
    lo[j] = Math.min(lo[j], pos[3 * i + j]); hi[j] = Math.max(hi[j], pos[3 * i + j]);
  }
  const centre = lo.map((l, j) => (l + hi[j]) / 2);
  const radius = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) || 1;
  const sh = (type, src) => { const s = gl.createShader(type); gl.shaderSource(s, src);
    gl.compileShader(s); return s; };
  const prog = gl.createProgram();
  gl.attachShader(prog, sh(gl.VERTEX_SHADER, `attribute vec3 p; attribute vec3 nn;
    attribute vec3 c; uniform mat4 m; varying vec3 vc; varying vec3 vn;
    void main() { gl_Position = m * vec4(p, 1.0); vc = c / 255.0; vn = nn; }`));
  gl.attachShader(prog, sh(gl.FRAGMENT_SHADER, `precision mediump float; varying vec3 vc;
    varying vec3 vn; uniform vec3 light; void main() {
    float l = 0.35 + 0.65 * abs(dot(normalize(vn), light)); gl_FragColor = vec4(vc * l, 1.0); }`));
  gl.linkProgram(prog); gl.useProgram(prog);
  const attr = (name, data, size, type, norm) => {
    const b = gl.createBuffer(); gl.bindBuffer(gl.ARRAY_BUFFER, b);
    gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
    const loc = gl.getAttribLocation(prog, name); gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, size, type, norm, 0, 0);
  };
  attr("p", pos, 3, gl.FLOAT, false); attr("nn", nrm, 3, gl.FLOAT, false);
  attr("c", col, 3, gl.UNSIGNED_BYTE, false);
  const ib = gl.createBuffer(); gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ib);
  gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, idx, gl.STATIC_DRAW);
  let yaw = 0, pitch = 0, dist = 1.2;  // opens on the first camera's view
  const mul = (a, b) => { const r = new Array(16).fill(0);
    for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) for (let k = 0; k < 4; k++)
      r[j * 4 + i] += a[k * 4 + i] * b[j * 4 + k]; return r; };
  function draw() {
    const s = 2 / radius, cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch),
      sp = Math.sin(pitch);
    const model = [s, 0, 0, 0, 0, s, 0, 0, 0, 0, s, 0,
      -s * centre[0], -s * centre[1], -s * centre[2], 1];
    const rotY = [cy, 0, -sy, 0, 0, 1, 0, 0, sy, 0, cy, 0, 0, 0, 0, 1];
    const rotX = [1, 0, 0, 0, 0, cp, sp, 0, 0, -sp, cp, 0, 0, 0, 0, 1];
    const view = [1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, -dist * 2, 1];
    const f = 1 / Math.tan(0.5), asp = canvas.width / canvas.height, nr = 0.05, fr = 100;
    const proj = [f / asp, 0, 0, 0, 0, f, 0, 0, 0, 0, (fr + nr) / (nr - fr), -1,
      0, 0, 2 * fr * nr / (nr - fr), 0];
    const m = mul(proj, mul(view, mul(rotX, mul(rotY, model))));
    gl.uniformMatrix4fv(gl.getUniformLocation(prog, "m"), false, new Float32Array(m));
    gl.uniform3fv(gl.getUniformLocation(prog, "light"), [0.3, 0.5, 0.8]);
    gl.viewport(0, 0, canvas.width, canvas.height); gl.enable(gl.DEPTH_TEST);
    gl.clearColor(1, 1, 1, 1); gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.drawElements(gl.TRIANGLES, idx.length, gl.UNSIGNED_INT, 0);
  }
  let drag = null;
  canvas.onmousedown = (e) => { drag = [e.clientX, e.clientY]; };
  window.onmouseup = () => { drag = null; };
  window.onmousemove = (e) => { if (!drag) return;
    yaw += (e.clientX - drag[0]) * 0.01; pitch += (e.clientY - drag[1]) * 0.01;
    drag = [e.clientX, e.clientY]; draw(); };
  canvas.onwheel = (e) => { e.preventDefault(); dist *= Math.exp(e.deltaY * 0.001); draw(); };
  draw();
  document.body.dataset.mesh = gl.getError() === gl.NO_ERROR ? "drawn" : "gl-error";
})();
"""
