"""3D export (PLY via open3d) of georeferenced points, the trajectory and the camera positions, and an
offscreen overview render.

Coordinates are mapping-frame ENU metres minus an ``origin`` offset (written to the run's JSON), so the
PLY files keep full precision in float32 viewers. Point colours: green = check point within its
sigmas' flagging tests, blue = other point, red = flagged. Rendering uses open3d's OffscreenRenderer,
which needs a Vulkan (e.g. software llvmpipe) or EGL device; it runs in a child process with a
timeout so that a missing or crashing renderer only yields "unavailable" and a reason.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

COLOR_CHECK = (0.1, 0.65, 0.2)
COLOR_OTHER = (0.15, 0.35, 0.85)
COLOR_FLAG = (0.9, 0.1, 0.1)
COLOR_TRACK = (0.2, 0.2, 0.2)
COLOR_CAMERA = (0.95, 0.6, 0.0)


def write_plys(folder: str | Path, points: np.ndarray, colors: np.ndarray, trajectory: np.ndarray,
               cameras: np.ndarray, origin: np.ndarray) -> dict[str, str]:
    """Write ``points.ply`` (coloured point cloud), ``trajectory.ply`` (line set) and ``cameras.ply``
    (projection centres) into ``folder``; all (N, 3) mapping-frame metres, ``origin`` subtracted."""
    import open3d as o3d

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    origin = np.asarray(origin, float)
    ok = np.isfinite(points).all(1)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[ok] - origin))
    pc.colors = o3d.utility.Vector3dVector(np.asarray(colors, float)[ok])
    cam = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(cameras, float) - origin))
    cam.paint_uniform_color(COLOR_CAMERA)
    tr = np.asarray(trajectory, float) - origin
    ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(tr),
                              o3d.utility.Vector2iVector(np.column_stack([np.arange(len(tr) - 1),
                                                                          np.arange(1, len(tr))])))
    ls.paint_uniform_color(COLOR_TRACK)
    out = {}
    for name, geom, writer in (("points.ply", pc, o3d.io.write_point_cloud),
                               ("cameras.ply", cam, o3d.io.write_point_cloud),
                               ("trajectory.ply", ls, o3d.io.write_line_set)):
        # open3d writes by file name: write a temporary file beside the target, then rename it
        tmp = folder / f".{name}.tmp.ply"
        try:
            if not writer(str(tmp), geom, write_ascii=False):
                raise RuntimeError(f"open3d could not write {folder / name}")
            os.replace(tmp, folder / name)
        finally:
            tmp.unlink(missing_ok=True)
        out[name] = str(folder / name)
    return out


def _render(folder: Path, png: Path, width: int, height: int) -> None:
    import open3d as o3d
    from open3d.visualization import rendering

    r = rendering.OffscreenRenderer(width, height)
    r.scene.set_background([1.0, 1.0, 1.0, 1.0])
    r.scene.view.set_post_processing(False)
    pts = o3d.io.read_point_cloud(str(folder / "points.ply"))
    cams = o3d.io.read_point_cloud(str(folder / "cameras.ply"))
    track = o3d.io.read_line_set(str(folder / "trajectory.ply"))
    mp = rendering.MaterialRecord()
    mp.shader, mp.point_size = "defaultUnlit", 9.0
    mc = rendering.MaterialRecord()
    mc.shader, mc.point_size = "defaultUnlit", 3.0
    ml = rendering.MaterialRecord()
    ml.shader, ml.line_width = "unlitLine", 2.0
    r.scene.add_geometry("track", track, ml)
    r.scene.add_geometry("cameras", cams, mc)
    r.scene.add_geometry("points", pts, mp)
    allp = np.vstack([np.asarray(pts.points), np.asarray(cams.points)])
    lo, hi = allp.min(0), allp.max(0)
    centre = (lo + hi) / 2
    span = float(np.max(hi - lo))
    eye = centre + np.array([-0.35, -0.6, 0.55]) * span * 1.1
    r.setup_camera(45.0, centre, eye, [0.0, 0.0, 1.0])
    o3d.io.write_image(str(png), r.render_to_image())


def render_overview(folder: str | Path, png: str | Path, width: int = 1000, height: int = 650,
                    timeout_s: float = 180.0) -> tuple[bool, str]:
    """Render the PLYs of ``folder`` into ``png`` offscreen; returns (ok, reason when not ok)."""
    folder, png = Path(folder), Path(png)
    cmd = [sys.executable, "-m", "mmsba.report.ply", str(folder), str(png), str(width), str(height)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return False, f"offscreen rendering did not finish within {timeout_s:.0f} s"
    if p.returncode != 0 or not png.is_file():
        tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or ["no output"]
        return False, f"offscreen rendering unavailable (open3d exit {p.returncode}: {tail[0][:200]})"
    return True, ""


if __name__ == "__main__":  # child process of render_overview
    folder_, png_, w_, h_ = sys.argv[1:5]
    try:
        _render(Path(folder_), Path(png_), int(w_), int(h_))
    except Exception as e:  # report the reason to the parent, which decides what to say
        print(json.dumps({"error": str(e)}), file=sys.stderr)
        sys.exit(3)
