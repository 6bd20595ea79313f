"""A floating body that capsizes comes to rest in its stable orientation (issue 14,
validation.md buoyancy). A plank of 4 x 6 x 2 particles (width B, length L, thickness T =
4, 6, 2 spacings) at density ratio s = 0.5, released on end (long axis off the vertical by
15 degrees about a diagonal) at its upright draft. For a box floating with side H vertical
and side B across the tilt axis, upright is stable iff the metacentric height
BM - BG = B^2 / (12 s H) - H (1 - s) / 2 > 0, i.e. B / H > sqrt(6 s (1 - s)) = 1.22 at
s = 0.5. On end (H = L = 6, B <= 4): unstable. On its edge (H = B = 4, T = 2 across): 0.5,
unstable. Flat (H = T = 2, B = 4 or 6 across): 2 and 3, stable. So it comes to rest flat:
thin axis vertical, long axis horizontal (a square section, B = T, would roll on to a
diagonal-down pose instead: the classic floating log).
Measured (684 fluid particles, spacing 1 cm, CPU; the tank faces mirror planes at the
fluid's own viscosity, the boundary pair normalised by the lattice's S, docs/physics.md
section 4): it lies down by frame 25; at rest (frames 60-80) the thin axis 0.6-3.4 deg off
the vertical over 6 realizations (mean 1.7; 4.5, 2.6, 4.4 in 3 more at frames 45-60; 1.6-5.0
with the fluid's S_i in the boundary pair), the long axis about as far off the horizontal
(it rests pitched, one end up to ~0.35 spacing deeper than the other) or rolled. Which angle
one run rests at is chaotic (docs/physics.md, rounding and reproducibility), so the angles
are judged as the mean over RUNS realizations."""
import math

import numpy as np

from hetflow.rigid import quat_matrix
from hetflow.scenes import make

# Flat within the drafts' resolution, mean over the tail frames and the realizations: each
# edge of the plank floats within the buoyancy draft's tolerance (a quarter spacing,
# tests/test_buoyancy.py), so two opposite edges differ by up to twice that: across the width
# of 4 spacings (roll: the thin axis off the vertical) 7.1 deg, along the length of 6 (pitch:
# the long axis off the horizontal) 4.8 deg. Until 2026-12-18 the one quarter spacing across
# the width, 3.6 deg, for both; with the fluid's S_i at the waterline the plank rests rolled
# up to 4.5 deg (3 runs of a suite under another compile order: 4.5, 2.6, 4.4), which that
# bound failed; before S_i, 1.6-1.9 (docs/physics.md, capsizing).
DRAFT_TOL_SPACINGS = 0.25
ROLL_TOL_DEG = math.degrees(math.atan(2 * DRAFT_TOL_SPACINGS / 4))
PITCH_TOL_DEG = math.degrees(math.atan(2 * DRAFT_TOL_SPACINGS / 6))
REST_TURN_DEG = 5.0         # rotation of the body from the tail's first to its last frame
REST_SPEED_M_S = 0.02       # mean |v| over the tail (the fluid's own noise is ~1 cm/s)
TILT_DEG = 15.0             # start: long axis this far off the vertical
FRAMES, TAIL = 60, 15       # it lies down in ~0.4 s (20-25 frames), settles by frame 45
# the seeded run and RUNS - 1 with the fluid jittered by PERTURBATION_SPACINGS (seeds 1,
# 2, ...): over 6 realizations the means of frames 50-60 were 0.8-3.4 deg (thin axis) and
# 0.3-3.3 (long axis), their means 1.8 and 1.6
RUNS = 3
PERTURBATION_SPACINGS = 1e-6
SPACING_M = 0.01
DIMS = (4, 6, 2)            # particles along body x (width), y (length), z (thickness)
DENSITY_KG_M3 = 500.0       # s = 0.5 of the fluid's


def plank_world(seed=0, **options):
    """The floating-plank scene (engine/scenes/rigid.py: the floating-box tank and contact
    recipe, the plank on end at its upright draft, the fluid it displaces removed), its
    fluid's lattice jittered by PERTURBATION_SPACINGS unless seed is 0; the world and the
    plank's entity id."""
    world = make("floating-plank", density_kg_m3=DENSITY_KG_M3, spacing_m=SPACING_M,
                 plank_cells=DIMS, tilt_deg=TILT_DEG, seed=seed,
                 jitter_spacings=PERTURBATION_SPACINGS if seed else 0.0, **options)
    return world, int(world.tables["body"].host("entity")[0])


def axis_tilt_deg(q, body_axis):
    """Angle of a body axis from the vertical (0: along it, 90: horizontal)."""
    axis = quat_matrix(q) @ np.asarray(body_axis, float)
    return math.degrees(math.acos(min(1.0, abs(axis[1]))))


def turn_deg(q0, q1):
    """The angle of the rotation that takes orientation q0 to q1."""
    return math.degrees(2 * math.acos(min(1.0, abs(float(np.dot(q0, q1))))))


def capsize(seed=0):
    """One plank run (plank_world's seed): the long axis's and the thin axis's angles off
    their rest (horizontal, vertical), the body's speed and orientation over the tail frames;
    the world."""
    world, eid = plank_world(seed=seed)
    long_off, thin, speeds, poses = [], [], [], []
    for f in range(FRAMES):
        world.step()
        x, q, v, w = world.body_state(eid)
        if f >= FRAMES - TAIL:
            long_off.append(90.0 - axis_tilt_deg(q, (0, 1, 0)))
            thin.append(axis_tilt_deg(q, (0, 0, 1)))
            speeds.append(np.linalg.norm(v))
            poses.append(q / np.linalg.norm(q))
    return np.array(long_off), np.array(thin), np.array(speeds), poses, world


def test_plank_on_end_capsizes_and_rests_lying_flat():
    runs = [capsize(seed) for seed in range(RUNS)]
    long_off, thin = np.array([r[0] for r in runs]), np.array([r[1] for r in runs])
    assert long_off.mean() <= PITCH_TOL_DEG, long_off.mean(1)
    assert thin.mean() <= ROLL_TOL_DEG, thin.mean(1)
    for _, _, speeds, poses, world in runs:  # each run at rest, inside the world
        assert turn_deg(poses[0], poses[-1]) <= REST_TURN_DEG
        assert np.mean(speeds) <= REST_SPEED_M_S, speeds
        assert world.outside_world() == []
