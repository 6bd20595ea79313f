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
Measured (659 fluid particles, spacing 1 cm, CPU; the tank faces mirror planes at the
fluid's own viscosity, the boundary pair normalised by the lattice's S, docs/physics.md
section 4): it lies down by frame 25; at rest (frames 60-80) the thin axis 0.6-3.4 deg off
the vertical over 6 realizations (mean 1.7; 4.5, 2.6, 4.4 in 3 more at frames 45-60; 1.6-5.0
with the fluid's S_i in the boundary pair), the long axis about as far off the horizontal
(it rests pitched, one end up to ~0.35 spacing deeper than the other) or rolled. Which angle
one run rests at is chaotic (docs/physics.md, rounding and reproducibility), so the angles
are judged as the mean over RUNS realizations."""
import numpy as np

from hetflow.tools.validate_floating import (PITCH_TOL_DEG, ROLL_TOL_DEG, run_plank,
                                             turn_deg)

# Flat within the drafts' resolution, mean over the tail frames and the realizations
# (tools/validate_floating.py: each edge of the plank within the buoyancy draft's quarter
# spacing, so roll atan(0.5/4) = 7.1 deg, pitch atan(0.5/6) = 4.8 deg). Until 2026-12-18 the
# one quarter spacing across the width, 3.6 deg, for both; with the fluid's S_i in the
# boundary pair the plank rests rolled up to 4.5 deg (3 runs of a suite under another compile
# order: 4.5, 2.6, 4.4), which that bound failed; before S_i, 1.6-1.9 (docs/physics.md,
# capsizing).
REST_TURN_DEG = 5.0         # rotation of the body from the tail's first to its last frame
REST_SPEED_M_S = 0.02       # mean |v| over the tail (the fluid's own noise is ~1 cm/s)
# the seeded run and RUNS - 1 realizations with the fluid jittered (seeds 1, 2, ...): over 6
# realizations the means of frames 50-60 were 0.8-3.4 deg (thin axis) and 0.3-3.3 (long
# axis), their means 1.8 and 1.6
RUNS = 3


def test_plank_on_end_capsizes_and_rests_lying_flat():
    runs = [run_plank(seed) for seed in range(RUNS)]
    pitch, roll = np.array([r["pitch_deg"] for r in runs]), np.array([r["roll_deg"] for r in runs])
    assert pitch.mean() <= PITCH_TOL_DEG, pitch.mean(1)
    assert roll.mean() <= ROLL_TOL_DEG, roll.mean(1)
    for r in runs:  # each run at rest, inside the world
        assert turn_deg(r["poses"][0], r["poses"][-1]) <= REST_TURN_DEG
        assert np.mean(r["speed_m_s"]) <= REST_SPEED_M_S, r["speed_m_s"]
        assert r["world"].outside_world() == []


def test_bench_validate_floating_reports_each_run_against_the_tolerances(monkeypatch, capsys):
    """`hetflow bench validate --floating-runs N`: N realizations per density and of the
    plank, each reported, judged with the tests' tolerances (the runs themselves stubbed:
    the tests above run them)."""
    from hetflow.cli import main
    from hetflow.tools import validate_floating as vf
    from hetflow.tools.bench_validate import ENSEMBLE_JITTER_SPACINGS
    seen = []

    def fake_floating(density_kg_m3, **options):
        seen.append(("box", density_kg_m3, options.get("seed", 0),
                     options.get("jitter_spacings", 0.0)))
        s = 0.01
        return {"info": {"spacing_m": s}, "archimedes": 0.04,
                "draft": 0.04 + (0.1 if options.get("seed") else 0.3) * s,  # seed 0: 0.3 > 0.25
                "mean_level_draft": 0.04}

    def fake_plank(seed):
        seen.append(("plank", seed))
        return {"pitch_deg": np.full(3, 1.0 + seed), "roll_deg": np.full(3, 2.0)}

    monkeypatch.setattr(vf, "run_floating", fake_floating)
    monkeypatch.setattr(vf, "run_plank", fake_plank)
    assert main(["bench", "validate", "--skip-dam-break", "--column-seconds", "0",
                 "--floating-runs", "2"]) == 0
    text = capsys.readouterr().out
    assert seen == [("box", d, k, ENSEMBLE_JITTER_SPACINGS if k else 0.0)
                    for d in vf.DENSITIES_KG_M3 for k in (0, 1)] + [("plank", 0), ("plank", 1)]
    assert text.count("floating box") == 6 and "+0.300 spacings" in text
    assert "roll 2.00 deg" in text and "pitch 1.50 deg" in text
    assert "drafts ok: False, plank ok: True" in text
