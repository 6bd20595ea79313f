"""Physics statistics of the current state (printed by the CLI, logged to Rerun)."""
import numpy as np


def fluid_stats(world) -> dict:
    f = world.fluid
    if len(f) == 0:
        return {"fluid_particles": 0}
    v, rho = f.host("v"), f.host("rho")
    rho0 = world.params.fluid.rest_density_kg_m3
    m = world.params.fluid.particle_mass_kg
    speed2 = np.einsum("ij,ij->i", v, v, dtype=np.float64)
    compression = np.maximum(rho.astype(np.float64) - rho0, 0.0) / rho0
    return {
        "fluid_particles": len(f),
        "density_error_mean": float(compression.mean()),
        "density_error_max": float(compression.max()),
        "kinetic_energy_J": float(0.5 * m * speed2.sum()),
        "max_speed_m_s": float(np.sqrt(speed2.max())),
    }


def world_stats(world) -> dict:
    stats = {"frame": world.frame, "time_s": world.time_s, "substeps_total": world.substeps}
    report = world.loop.last_report
    if report is not None:
        stats.update(substeps=report.substeps, dt_s=report.dt_s)
    stats.update(fluid_stats(world))
    for extra in getattr(world, "stats_providers", ()):
        stats.update(extra(world))
    return stats
