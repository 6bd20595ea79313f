"""Floating bodies (validation.md, buoyancy; issue 14): the Archimedes draft of the
floating-box scene and the rest pose of the floating-plank scene, one run or an ensemble of
realizations (the fluid's lattice jittered: which packing the fluid settles into, and so a
body's exact draft and rest angle, is chaotic; docs/physics.md, rounding and
reproducibility). tests/test_buoyancy.py and tests/test_capsize.py judge these runs with the
tolerances below; `hetflow bench validate --floating-runs N` reports their spread.
"""
import math

import numpy as np

from hetflow.rigid import quat_matrix
from hetflow.scenes import make
from hetflow.tools.bench_validate import ensemble_options

# Archimedes' draft within a quarter spacing, from the level of the fluid the box floats in
# (surrounding_level); from the tank's mean volume level within +-0.15 (issue 14)
DRAFT_TOL_SPACINGS = 0.25
MEAN_LEVEL_DRAFT_SPACINGS = (-0.15, 0.15)
WALL_BAND_SPACINGS = 2.0   # surrounding_level leaves out the fluid this close to a side face
FLOAT_FRAMES, FLOAT_TAIL = 40, 20   # settled by frame ~20 (docs/rigid.md: frames 20-40)
DENSITIES_KG_M3 = (500.0, 650.0, 800.0)
# The plank rests flat within the drafts' resolution: each edge within DRAFT_TOL_SPACINGS, so
# two opposite edges within twice that, across its width (roll: the thin axis off the
# vertical) and along its length (pitch: the long axis off the horizontal).
PLANK_CELLS = (4, 6, 2)    # width, length, thickness in spacings (body x, y, z)
ROLL_TOL_DEG = math.degrees(math.atan(2 * DRAFT_TOL_SPACINGS / PLANK_CELLS[0]))
PITCH_TOL_DEG = math.degrees(math.atan(2 * DRAFT_TOL_SPACINGS / PLANK_CELLS[1]))
PLANK_FRAMES, PLANK_TAIL = 60, 15   # it lies down in ~0.4 s (20-25 frames), settles by 45
# A realization (bench_validate.ensemble_options): seed 0 the seeded lattice, seed k >= 1
# the lattice moved by up to ENSEMBLE_JITTER_SPACINGS (scenes.fluid.jittered).


def mean_volume_level(world, info, bottom_m):
    """The free surface from the fluid's volume (its mass at rest density: N s^3) over the
    whole tank: level = (N s^3 - A_box bottom) / (A_tank - A_box) (robust to the splashes and
    the heaped surface a particle percentile would read)."""
    lo, hi = world.params.container.min_m, world.params.container.max_m
    a_tank = (hi[0] - lo[0]) * (hi[2] - lo[2])
    a_box = info["box_height_m"] ** 2
    v_fluid = len(world.fluid) * info["spacing_m"] ** 3
    return (v_fluid - a_box * max(bottom_m, 0.0)) / (a_tank - a_box)


def surrounding_level(world, info, centre_m, band=WALL_BAND_SPACINGS):
    """The free surface of the fluid around the box, by volume: the fluid above the box's
    bottom plane, outside the box's columns and at least `band` spacings from the tank's side
    faces, per unit of that area (N s^3 / area) over the bottom."""
    s, half = info["spacing_m"], 0.5 * info["box_height_m"]
    lo, hi = np.asarray(world.params.container.min_m), np.asarray(world.params.container.max_m)
    x = world.fluid.host("x").astype(np.float64)
    xz = x[:, [0, 2]]
    away = np.all((xz >= lo[[0, 2]] + band * s) & (xz <= hi[[0, 2]] - band * s), axis=1)
    outside = np.any(np.abs(xz - np.asarray(centre_m)[[0, 2]]) >= half, axis=1)
    bottom = centre_m[1] - half
    ring = np.prod(hi[[0, 2]] - lo[[0, 2]] - 2 * band * s) - (2 * half) ** 2
    return bottom + (away & outside & (x[:, 1] >= bottom)).sum() * s ** 3 / ring


def run_floating(density_kg_m3, frames=FLOAT_FRAMES, tail=FLOAT_TAIL, **scene):
    """One floating-box run: drafts (from surrounding_level and from mean_volume_level),
    mean vertical speed and mean fluid force on the box over the last `tail` frames, m g,
    the box's last position, the Archimedes draft and the world."""
    world = make("floating-box", density_kg_m3=density_kg_m3, gravity_ramp_s=0.1, **scene)
    info = world.scene_info
    eid = int(world.tables["body"].host("entity")[0])
    speeds, lifts, drafts, mean_drafts = [], [], [], []
    half = 0.5 * info["box_height_m"]
    for f in range(frames):
        world.step()
        x, q, v, w = world.body_state(eid)
        if f >= frames - tail:
            bottom, top = x[1] - half, x[1] + half
            drafts.append(min(surrounding_level(world, info, x), top) - bottom)
            mean_drafts.append(min(mean_volume_level(world, info, bottom), top) - bottom)
            speeds.append(v[1])
            lifts.append(world.tables["rigid_particle"].host("force_fluid")[:, 1]
                         .astype(float).sum())
    mg = float(world.tables["body"].host("mass_kg")[0]) * 9.81
    return {"world": world, "info": info, "draft": np.mean(drafts),
            "mean_level_draft": np.mean(mean_drafts), "speed": np.mean(speeds),
            "lift": np.mean(lifts), "mg": mg, "x": x,
            "archimedes": info["density_ratio"] * info["box_height_m"]}


def axis_tilt_deg(q, body_axis):
    """Angle of a body axis from the vertical (0: along it, 90: horizontal)."""
    axis = quat_matrix(q) @ np.asarray(body_axis, float)
    return math.degrees(math.acos(min(1.0, abs(axis[1]))))


def turn_deg(q0, q1):
    """The angle of the rotation that takes orientation q0 to q1."""
    return math.degrees(2 * math.acos(min(1.0, abs(float(np.dot(q0, q1))))))


def run_plank(seed=0, frames=PLANK_FRAMES, tail=PLANK_TAIL, **scene):
    """One floating-plank run (realization `seed`): over the last `tail` frames the long
    axis's angle off the horizontal (pitch), the thin axis's off the vertical (roll), the
    body's speed and orientation; the world."""
    world = make("floating-plank", plank_cells=PLANK_CELLS, **ensemble_options(seed), **scene)
    eid = int(world.tables["body"].host("entity")[0])
    pitch, roll, speeds, poses = [], [], [], []
    for f in range(frames):
        world.step()
        x, q, v, w = world.body_state(eid)
        if f >= frames - tail:
            pitch.append(90.0 - axis_tilt_deg(q, (0, 1, 0)))
            roll.append(axis_tilt_deg(q, (0, 0, 1)))
            speeds.append(np.linalg.norm(v))
            poses.append(q / np.linalg.norm(q))
    return {"pitch_deg": np.array(pitch), "roll_deg": np.array(roll),
            "speed_m_s": np.array(speeds), "poses": poses, "world": world}


def floating_study(runs, densities=DENSITIES_KG_M3):
    """The drafts (minus Archimedes, in spacings) of `runs` realizations at each density and
    the plank's mean rest angles over `runs` realizations, with the tolerances: a dict for
    `hetflow bench validate`."""
    drafts = []
    for d in densities:
        for seed in range(runs):
            r = run_floating(d, **ensemble_options(seed))
            s = r["info"]["spacing_m"]
            drafts.append({"density_kg_m3": d, "run": seed,
                           "draft_spacings": (r["draft"] - r["archimedes"]) / s,
                           "mean_level_draft_spacings":
                           (r["mean_level_draft"] - r["archimedes"]) / s})
    planks = []
    for seed in range(runs):
        r = run_plank(seed)
        planks.append({"run": seed, "pitch_deg": float(r["pitch_deg"].mean()),
                       "roll_deg": float(r["roll_deg"].mean())})
    lo, hi = MEAN_LEVEL_DRAFT_SPACINGS
    pitch = float(np.mean([p["pitch_deg"] for p in planks]))
    roll = float(np.mean([p["roll_deg"] for p in planks]))
    return {"drafts": drafts, "planks": planks, "plank_pitch_deg": pitch, "plank_roll_deg": roll,
            "drafts_ok": all(abs(d["draft_spacings"]) <= DRAFT_TOL_SPACINGS
                             and lo <= d["mean_level_draft_spacings"] <= hi for d in drafts),
            "plank_ok": pitch <= PITCH_TOL_DEG and roll <= ROLL_TOL_DEG,
            "tolerances": {"draft_spacings": DRAFT_TOL_SPACINGS,
                           "mean_level_draft_spacings": MEAN_LEVEL_DRAFT_SPACINGS,
                           "pitch_deg": PITCH_TOL_DEG, "roll_deg": ROLL_TOL_DEG}}
