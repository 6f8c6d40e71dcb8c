"""`mmsba images-to-project`: photos (+ ground control) → a project folder for `mmsba block-ba` (parsing only;
the work is :func:`mmsba.images.project.images_to_project`)."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command("images-to-project")
    def images_to_project(
        image_dir: Path = typer.Argument(..., help="folder of photos (jpg, png, tif)"),
        out: Path = typer.Option(..., help="project folder to write"),
        gcp: Path | None = typer.Option(None, help="ground control: OpenDroneMap/OpenSfM gcp_list.txt or OpenSfM "
                                                   "ground_control_points.json"),
        gcp_sigma: tuple[float, float] = typer.Option((0.02, 0.02), help="control survey sigma, horizontal and "
                                                                         "vertical (m): the files carry none"),
        check: str = typer.Option("", help="comma-separated ground control ids to keep as check points"),
        gcp_pixel_sigma: float = typer.Option(1.0, help="sigma of the control points' image measurements (px)"),
        tie_sigma: float = typer.Option(1.0, help="sigma of the tie points' image measurements (px)"),
        gps_sigma: float = typer.Option(5.0, help="GPS horizontal sigma (m) where EXIF states none"),
        gps_vertical_factor: float = typer.Option(3.0, help="GPS vertical sigma = factor × horizontal"),
        no_gps: bool = typer.Option(False, "--no-gps", help="write no position priors from EXIF GPS"),
        masks: Path | None = typer.Option(None, help="folder of masks IMAGE.png (COLMAP's convention)"),
        max_image_size: int = typer.Option(3200, help="images are downscaled to this size for SIFT (px)"),
    ) -> None:
        """Extract and match SIFT features (pycolmap), read EXIF focal length and GPS, reconstruct, georeference
        the model on the ground control (or the GPS) and write a project folder that `mmsba block-ba` adjusts
        (GPS as position priors, control points with their sigmas, tie points, start poses in eop.csv).

        Example: mmsba images-to-project photos/ --gcp photos/gcp_list.txt --out project &&
        mmsba block-ba project --refine-intrinsics focal,radial --out block
        """
        from mmsba.images.project import ImagesOptions, images_to_project
        from mmsba.images.sfm import SfmOptions

        with fail_cleanly():
            opts = ImagesOptions(gcp=gcp, gcp_sigma_m=tuple(gcp_sigma),
                                 check=tuple(c.strip() for c in check.split(",") if c.strip()),
                                 gcp_pixel_sigma_px=gcp_pixel_sigma, tie_sigma_px=tie_sigma,
                                 gps_sigma_default_m=gps_sigma, gps_vertical_factor=gps_vertical_factor,
                                 use_gps=not no_gps, sfm=SfmOptions(max_image_size=max_image_size, mask_dir=masks))
            with console.status("images → project") as status:
                project, s = images_to_project(image_dir, out, opts, say=lambda m: status.update(f"images: {m}"))
            console.print(f"project → {out}: {s['registered']} of {s['images']} images registered, "
                          f"{s['tie_points']} tie points, {len(project.control_points)} ground control points, "
                          f"{s.get('gps_priors', 0)} GPS priors; aligned to {s['alignment']['from']} "
                          f"(RMS {s['alignment']['rms_residual_m']:.3f} m)")
            if s["not_registered"]:
                console.print(f"not registered (left out): {', '.join(s['not_registered'])}")
