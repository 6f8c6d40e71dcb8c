"""OpenSfM's Berlin example from the images alone: `mmsba images-to-project` + `mmsba block-ba`, the ground
control residuals beside OpenSfM's own reconstruction of the same images, and every control point held out
once as a check point (docs/block.md, "Real images").

Run: PYTHONPATH=$PWD python benchmarks/images_berlin.py [--data ../shared/data/opensfm_berlin]
     [--max-image-size 1600] [--gcp-pixel-sigma 1.0] [--gcp-sigma 0.02] [--max-rounds 200]
     [--refine focal,radial] [--variance-components] [--json out.json]

Both reconstructions are compared the same way: each control point triangulated from the reconstruction's
poses and cameras (its survey not used), minus its surveyed position (m, ENU), and the RMS reprojection
residual (px) of its measurements at that triangulated point. Then "adjusted": mmsba's adjusted control
point (its survey a prior at --gcp-sigma) minus surveyed. Then leave-one-out: the block adjusted with that
point as a check point (its coordinates never enter), adjusted − surveyed with the NEES/3 of its stated
covariance.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

from mmsba.adjust.datum import umeyama
from mmsba.block.adjust import BlockOptions, block_adjust
from mmsba.block.variance import adjust_with_variance_components
from mmsba.geometry.frames import MappingFrame
from mmsba.images.gcp import read_gcp_list
from mmsba.images.project import ImagesOptions, images_to_project
from mmsba.images.sfm import SfmOptions, triangulate_rays
from mmsba.interop.opensfm import read_reconstruction
from mmsba.io.cameras import CameraModel
from mmsba.io.project import load_project


def triangulated_residuals(poses: dict[str, object], cams: dict[str, CameraModel], gc, frame: MappingFrame):
    """Per control point: triangulated (from ``poses`` cam_from_world Rigid3 and ``cams`` per image) −
    surveyed (ENU m in ``frame``), and the RMS reprojection residual (px) there."""
    out = {}
    survey = frame.enu_from_geodetic(gc.lla[:, 0], gc.lla[:, 1], gc.lla[:, 2]).reshape(-1, 3)
    for j, pid in enumerate(gc.ids):
        rows = [k for k, p in enumerate(gc.point_ids) if p == pid and gc.image_names[k] in poses]
        if len(rows) < 2:
            continue
        cs, ds = [], []
        for k in rows:
            cfw = poses[gc.image_names[k]]
            ray = cams[gc.image_names[k]].unproject(gc.xy[k:k + 1])[0]
            wfc = cfw.inverse()
            cs.append(wfc.t)
            ds.append(wfc.R @ ray)
        X = triangulate_rays(np.array(cs), np.array(ds))
        rp = [cams[gc.image_names[k]].project(poses[gc.image_names[k]].apply(X[None]))[0] - gc.xy[k] for k in rows]
        out[pid] = {"d": (X - survey[j]).tolist(), "rms_px": float(np.sqrt(np.mean(np.sum(np.square(rp), 1)))),
                    "images": len(rows)}
    return out


def poses_and_cameras(res, project) -> tuple[dict, dict]:
    """cam_from_world and the (adjusted) camera of each image of a block-BA result."""
    cams = res.state["cameras"]
    poses = {img: res.world_from_body[k].inverse()
             for img, k in zip(project.images.ids, res.state["image_exposure"], strict=True)}
    return poses, {img: cams[c] for img, c in zip(project.images.ids, project.images.camera_ids, strict=True)}


def rms3(ds) -> list[float]:
    d = np.array(ds, float).reshape(-1, 3)
    return np.sqrt(np.mean(d**2, axis=0)).tolist() + [float(np.sqrt(np.mean(np.sum(d**2, 1))))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path,
                    default=Path(__file__).resolve().parents[1].parent / "shared/data/opensfm_berlin")
    ap.add_argument("--max-image-size", type=int, default=1600)
    ap.add_argument("--gcp-pixel-sigma", type=float, default=1.0)
    ap.add_argument("--gcp-sigma", type=float, default=0.02)
    ap.add_argument("--max-rounds", type=int, default=200)
    ap.add_argument("--refine", default="focal,radial", help="intrinsics to refine (comma list; '' holds EXIF)")
    ap.add_argument("--variance-components", action="store_true",
                    help="re-weight each group by its sigma0 (mmsba.block.variance) in the adjustments")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    gcp = a.data / "gcp_list.txt"
    gc = read_gcp_list(gcp)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        opts = ImagesOptions(gcp=gcp, gcp_sigma_m=(a.gcp_sigma, a.gcp_sigma), gcp_pixel_sigma_px=a.gcp_pixel_sigma,
                             sfm=SfmOptions(max_image_size=a.max_image_size, mask_dir=a.data / "masks"))
        project, s = images_to_project(a.data / "images", Path(tmp) / "project", opts, say=lambda m: None)
        project = load_project(Path(tmp) / "project")
    t_sfm = time.perf_counter() - t0
    frame = project.field.frame
    bo = BlockOptions(refine_intrinsics=tuple(x for x in a.refine.split(",") if x), max_rounds=a.max_rounds)
    t1 = time.perf_counter()
    def adjust(p):
        if a.variance_components:
            return adjust_with_variance_components(p, project.cameras, bo)[0]
        return block_adjust(p, None, project.cameras, bo)

    res = adjust(project)
    t_ba = time.perf_counter() - t1
    ours = triangulated_residuals(*poses_and_cameras(res, project), gc, frame)
    idx = {p: i for i, p in enumerate(res.point_ids)}
    cp = project.control_points
    # the images' own shape: the control's survey at 10 m only sets a datum (three GPS positions on a line
    # leave the roll about it free), so the control does not bend the block
    free = block_adjust(replace(project, control_points=replace(cp, sigma=np.full_like(cp.sigma, 10.0))), None,
                        project.cameras, bo)  # (no re-weighting: the survey's sigma is the point here)
    ours_free = triangulated_residuals(*poses_and_cameras(free, project), gc, frame)
    adjusted = {p: (res.point_xyz[idx[p]] - cp.xyz[j]).tolist() for j, p in enumerate(cp.ids) if p in idx}
    osfm = read_reconstruction(a.data / "reconstruction_example.json")
    of = osfm.frame()
    o_cams = {sid: osfm.cameras[osfm.shot_camera[sid]] for sid in osfm.cam_from_world}
    theirs = triangulated_residuals(osfm.cam_from_world, o_cams, gc, of)
    # leave one out
    loo = {}
    for j, p in enumerate(cp.ids):
        roles = ["check" if k == j else r for k, r in enumerate(cp.role)]
        pj = replace(project, control_points=replace(cp, role=roles))
        r = adjust(pj)
        i = r.point_ids.index(p) if p in r.point_ids else None
        if i is None:
            loo[p] = None
            continue
        d = r.point_xyz[i] - cp.xyz[j]
        loo[p] = {"d": d.tolist(), "nees3": float(d @ np.linalg.solve(r.point_cov[i], d) / 3),
                  "sigma": np.sqrt(np.diag(r.point_cov[i])).tolist(), "sigma0": r.sigma0}
    both = [p for p in gc.ids if p in theirs and p in ours and p in ours_free]
    survey = dict(zip(gc.ids, frame.enu_from_geodetic(gc.lla[:, 0], gc.lla[:, 1], gc.lla[:, 2]).reshape(-1, 3),
                      strict=True))
    for tri in (theirs, ours, ours_free):  # shape alone: each model's triangulated points fitted by a similarity
        X = np.array([survey[p] + tri[p]["d"] for p in both])
        sc, R, t = umeyama(X, np.array([survey[p] for p in both]))
        for p, x in zip(both, X, strict=True):
            tri[p]["d_sim"] = (sc * R @ x + t - survey[p]).tolist()
    print(f"Berlin: {s['registered']} of {s['images']} images, {s['tie_points']} tie points, {len(gc.ids)} control "
          f"points ({len(gc.xy)} measurements); images-to-project {t_sfm:.0f} s (SIFT at {a.max_image_size} px), "
          f"block BA {t_ba:.1f} s, sigma0 {res.sigma0:.3f}, {res.counts['measurements_flagged']} flagged in "
          f"{res.rounds} rounds (GCP pixel sigma {a.gcp_pixel_sigma} px, survey sigma {a.gcp_sigma} m"
          + (f"; re-weighted by {res.counts['variance_component_factors']}" if a.variance_components else "") + ")")
    vc = res.counts["variance_components"]
    print("variance components: " + ", ".join(f"{k} {v['sigma0']:.2f} (r {v['redundancy']:.1f})"
                                              for k, v in vc.items()))
    fl = [f for f in res.flagged if f["role"] == "control"]
    print(f"control measurements flagged: {len(fl)} of {len(gc.xy)}: "
          + ", ".join(f"{f['point_id']}@{f['image_id']} (w {f['w']:.1f})" for f in fl))
    print("\n| point | images | OpenSfM: triangulated − surveyed E, N, U (m) | after similarity (m) | px "
          "| mmsba: triangulated − surveyed (m) | after similarity (m) | px | mmsba adjusted − surveyed (m) "
          "| held out: adjusted − surveyed (m) | its sigmas (m) | NEES/3 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    f3 = lambda v: ", ".join(f"{x:+.3f}" for x in v) if v is not None else "—"  # noqa: E731
    for p in gc.ids:
        t, o, ad, lo = theirs.get(p, {}), ours.get(p, {}), adjusted.get(p), loo.get(p) or {}
        px = lambda d: f"{d['rms_px']:.2f}" if d else "—"  # noqa: E731
        print(f"| {p} | {o.get('images', '—')} | {f3(t.get('d'))} | {f3(t.get('d_sim'))} | {px(t)} | "
              f"{f3(o.get('d'))} | {f3(o.get('d_sim'))} | {px(o)} | {f3(ad)} | {f3(lo.get('d'))} | "
              f"{', '.join(f'{x:.3f}' for x in lo['sigma']) if lo else '—'} | "
              f"{format(lo['nees3'], '.1f') if lo else '—'} |")
    for name, tri in (("OpenSfM", theirs), ("mmsba", ours), ("mmsba, control at 10 m (shape from the images)",
                                                              ours_free)):
        print(f"{name}, the {len(both)} points both triangulate: RMS E, N, U, 3D "
              f"{f3(rms3([tri[p]['d'] for p in both]))} m; after a similarity "
              f"{f3(rms3([tri[p]['d_sim'] for p in both]))} m; reprojection "
              f"{np.sqrt(np.mean([tri[p]['rms_px'] ** 2 for p in both])):.2f} px")
    held = [p for p in loo if loo[p]]
    nees = np.array([loo[p]["nees3"] * 3 for p in held])
    lo95, hi95 = stats.chi2.ppf([0.025, 0.975], 3 * len(held)) / (3 * len(held))
    print(f"held out one at a time ({len(held)} of {len(loo)} points; the others not adjusted as check points: "
          f"too few rays or too little parallax left): RMS "
          f"{f3(rms3([loo[p]['d'] for p in held]))} m, pooled NEES/3 {nees.sum() / (3 * len(held)):.2f} "
          f"(95 % interval for an honest sigma {lo95:.2f}–{hi95:.2f})")
    if a.json:
        a.json.write_text(json.dumps({"summary": s, "opensfm": theirs, "mmsba": ours, "adjusted": adjusted,
                                      "leave_one_out": loo, "control_at_10_m": ours_free, "variance_components": vc,
                                      "sigma0": res.sigma0,
                                      "flagged": res.flagged, "options": vars(a),
                                      "seconds": {"images_to_project": t_sfm, "block_ba": t_ba}},
                                     indent=1, default=str))


if __name__ == "__main__":
    main()
