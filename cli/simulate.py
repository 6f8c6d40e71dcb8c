"""`mmsba simulate`: write a simulated project and its truth."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def _progress():
    from rich.progress import Progress

    return Progress(console=console, transient=True)


def register(app: typer.Typer) -> None:
    @app.command()
    def simulate(
        scenario: str = typer.Option("calibration", help="calibration | survey"),
        seed: int = typer.Option(0, help="random seed: the same seed gives the same files"),
        out: Path = typer.Option(..., help="output folder; gets project/ and truth/"),
        noise_px: float = typer.Option(0.5, help="image measurement noise sigma (px)"),
        blunders: float = typer.Option(0.0, help="fraction of measurements made blunders of 3-20 px"),
        indoor_minutes: float = typer.Option(10.0, help="survey: GNSS outage (indoor) duration, 0 = open sky"),
        exposure_interval: float = typer.Option(2.0, help="survey: seconds between exposures"),
        exact_cameras: bool = typer.Option(False, help="write the true intrinsics instead of nominal ones"),
        render: bool = typer.Option(False, help="also render the images (project/images/) with the field's "
                                    "markers (ids in field.toml)"),
        max_exposures: int = typer.Option(None, help="render: only the first N exposures (all cameras)"),
        marker_size: float = typer.Option(0.5, help="render: marker side (m)"),
        blur: float = typer.Option(0.6, help="render: Gaussian blur sigma (px)"),
        image_noise: float = typer.Option(2.0, help="render: sensor noise sigma (grey levels of 255)"),
        jobs: int = typer.Option(1, help="render: worker processes"),
    ) -> None:
        """Simulate a cart mission with a Ladybug-like rig and write it as a project plus truth.

        Example: mmsba simulate --scenario calibration --seed 1 --out sim1
        (rendered: mmsba simulate --scenario calibration --render --max-exposures 4 --out sim1)
        """
        from mmsba.provenance import record_run
        from mmsba.sim.scenario import simulate as run

        with fail_cleanly():
            opts = dict(noise_px=noise_px, blunder_fraction=blunders, indoor_minutes=indoor_minutes,
                        exposure_interval_s=exposure_interval, exact_cameras=exact_cameras)
            if render:
                from mmsba.sim.render import RenderOptions, add_marker_targets, render_simulation
                from mmsba.sim.scenario import SimOptions, run_simulation, write_simulation

                with console.status(f"simulating {scenario} (seed {seed})"):
                    sim = run_simulation(SimOptions(scenario=scenario, seed=seed, **opts))
                    spec = add_marker_targets(sim, marker_size)
                    proj, truth = write_simulation(sim, out)
                ropts = RenderOptions(blur_px=blur, noise_dn=image_noise)
                with _progress() as bar:
                    task = bar.add_task("rendering images", total=None)
                    rs = render_simulation(sim, out, spec, ropts, max_exposures, jobs,
                                           progress=lambda k, n: bar.update(task, completed=k, total=n))
                console.print(f"rendered {rs['images']} images, {rs['markers_drawn']} markers "
                              f"({rs['fully_visible']} fully visible) → {proj / 'images'}")
                opts |= {"render": True, "max_exposures": max_exposures, "marker_size_m": marker_size,
                         "blur_px": blur, "image_noise_dn": image_noise}
            else:
                with console.status(f"simulating {scenario} (seed {seed})"):
                    sim, proj, truth = run(scenario, seed, out, **opts)
            record_run(out, "simulate", {"scenario": scenario, "seed": seed, **opts})
            console.print(f"{scenario}: {len(sim.project.images)} images, "
                          f"{len(sim.project.observations)} measurements, "
                          f"{len(sim.project.control_points)} surveyed points → {proj}  (truth: {truth})")
