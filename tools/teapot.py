"""The Utah teapot as a closed triangle mesh, from Newell's 32 bicubic Bezier patches
(assets/newell-teapot.txt, public domain; z up). The paper's rigid body (section 3.2, Fig. 2;
76 particles in its tables).

    python -m hetflow.tools.teapot -o assets/teapot.obj [--segments 8]

As tessellated, the patch surface is not closed. After welding the patch seams, six boundary
loops remain: the gap between the lid's outer edge (r = 1.3) and the rim's inner edge (r = 1.4)
at z = 2.4, both ends of the handle tube, and both ends of the spout tube (the base inside the
body, the tip open). We close them without any boolean union:
- the lid gap is bridged by a flat annulus at z = 2.4 (the lid sits on the rim), which makes
  body + lid + bottom one closed shell;
- each tube end is capped with a triangle fan to its centroid (the handle ends and the spout base
  are hidden inside the body; the spout tip gets a flat cap, so the spout is no longer hollow).
The result is three closed, consistently outward-wound shells (body, handle, spout): watertight
by the edge test (every edge in exactly two faces) but self-intersecting where the handle and
spout pierce the body. The voxelizer's winding-number pairing fills the overlaps correctly.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

from hetflow.tools.voxelize import boundary_loops, cap_loops, orient_shells

DATA_FILE = "newell-teapot.txt"  # in hetflow.assets (hetflow.resources.packaged)
WELD_DIGITS = 8  # seam vertices closer than ~1e-8 are one vertex
LID_GAP_Z = 2.4


def read_newell(path=None) -> tuple:
    """(control points (306,3) float64, patches (32,16) zero-based indices) of Newell's data
    (`path`, default the packaged assets/newell-teapot.txt)."""
    if path is None:
        from hetflow.resources import packaged
        path = packaged(DATA_FILE)
    rows = [line.split() for line in Path(path).read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    n_vertices = int(rows[0][1])
    points = np.array(rows[1:1 + n_vertices], dtype=np.float64)
    n_patches = int(rows[1 + n_vertices][1])
    patches = np.array(rows[2 + n_vertices:2 + n_vertices + n_patches], dtype=np.int64) - 1
    if points.shape != (n_vertices, 3) or patches.shape != (n_patches, 16):
        raise ValueError(f"{path}: malformed Newell patch data")
    return points, patches


def bernstein(t: np.ndarray) -> np.ndarray:
    """Cubic Bernstein basis (len(t), 4); exact [1,0,0,0] / [0,0,0,1] at t = 0 / 1."""
    s = 1.0 - t
    return np.stack([s ** 3, 3 * t * s ** 2, 3 * t ** 2 * s, t ** 3], axis=1)


def tessellate(points, patches, segments: int) -> tuple:
    """Every patch as an (n+1)^2 vertex grid, two triangles per cell (unwelded)."""
    basis = bernstein(np.linspace(0.0, 1.0, segments + 1))
    control = points[patches].reshape(len(patches), 4, 4, 3)
    grid = np.einsum("ui,vj,pijk->puvk", basis, basis, control)  # (P, n+1, n+1, 3)
    n1 = segments + 1
    i, j = np.meshgrid(np.arange(segments), np.arange(segments), indexing="ij")
    a = (i * n1 + j).ravel()
    quads = np.stack([a, a + n1, a + n1 + 1, a + 1], axis=1)
    cell = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    faces = (cell[None] + (np.arange(len(patches)) * n1 * n1)[:, None, None]).reshape(-1, 3)
    return grid.reshape(-1, 3), faces


def weld(vertices, faces) -> tuple:
    """Merge coincident vertices (patch seams, poles); drop faces that collapse."""
    _, first, inverse = np.unique(np.round(vertices, WELD_DIGITS), axis=0, return_index=True,
                                  return_inverse=True)
    faces = inverse.reshape(-1)[faces]
    ok = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return vertices[first], faces[ok]


def bridge(vertices, inner, outer) -> np.ndarray:
    """Triangles of a flat annulus between two loops of equal size, matched by angle."""
    def by_angle(loop):
        return loop[np.argsort(np.arctan2(vertices[loop, 1], vertices[loop, 0]))]

    a, b = by_angle(inner), by_angle(outer)
    a1, b1 = np.roll(a, -1), np.roll(b, -1)
    return np.concatenate([np.stack([a, b, b1], 1), np.stack([a, b1, a1], 1)])


def close_loops(vertices, faces, loops) -> tuple:
    """Bridge the lid gap, cap every other loop. Returns (vertices, faces, notes)."""
    radius = [np.hypot(*vertices[loop, :2].T).mean() for loop in loops]
    flat = [np.ptp(vertices[loop, 2]) < 1e-9 and abs(vertices[loop[0], 2] - LID_GAP_Z) < 1e-9
            for loop in loops]
    rings = [k for k in range(len(loops)) if flat[k] and radius[k] < 1.45]
    new_faces, notes = [faces], []
    if len(rings) == 2 and len(loops[rings[0]]) == len(loops[rings[1]]):
        inner, outer = sorted(rings, key=lambda k: radius[k])
        new_faces.append(bridge(vertices, loops[inner], loops[outer]))
        notes.append(f"bridged lid gap r={radius[inner]:.2f}..{radius[outer]:.2f} at z={LID_GAP_Z}")
    else:
        rings = []
    tubes = [loop for k, loop in enumerate(loops) if k not in rings]
    vertices, faces = cap_loops(vertices, np.concatenate(new_faces), tubes)
    for loop in tubes:
        centre = np.round(vertices[loop].mean(axis=0), 3).tolist()
        notes.append(f"capped tube end of {len(loop)} edges at {centre}")
    return vertices, faces, notes


def build_teapot(segments: int = 8, data_path=None) -> tuple:
    """(trimesh.Trimesh, notes): closed, outward-wound, self-intersecting teapot."""
    import trimesh

    if segments < 2:
        raise ValueError(f"segments must be >= 2, got {segments}")
    points, patches = read_newell(data_path)
    vertices, faces = weld(*tessellate(points, patches, segments))
    loops = boundary_loops(faces)
    notes = [f"{len(patches)} patches x {segments}x{segments} cells; after welding seams: "
             f"{len(loops)} open boundary loops"]
    vertices, faces, more = close_loops(vertices, faces, loops)
    faces, _, shells = orient_shells(vertices, faces)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    notes += more + [f"{shells} closed shells (body, handle, spout) that intersect; "
                     f"watertight={mesh.is_watertight}, "
                     f"winding consistent={mesh.is_winding_consistent}"]
    return mesh, notes


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Newell teapot patches -> closed mesh")
    parser.add_argument("-o", "--output", default="assets/teapot.obj")
    parser.add_argument("--segments", type=int, default=8, help="cells per patch side")
    args = parser.parse_args(argv)
    mesh, notes = build_teapot(args.segments)
    for note in notes:
        print(f"teapot: {note}", file=sys.stderr)
    mesh.export(args.output)
    print(f"{args.output}: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles, "
          f"volume {mesh.volume:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
