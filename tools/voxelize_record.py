"""`hetflow voxelize --record out.rrd`: the mesh, its particles and the depth peeling that
made them, so the fill can be inspected in Rerun.

Entity paths (mesh coordinates; `up` picks the view's up axis, the teapot's is z):

    mesh                      Mesh3D, static
    particles                 Points3D, static: the asset's particles (all axes combined)
    peel/<axis>/layer         Points3D per step of the `layer` timeline: the k-th crossing of
                              every ray cast along <axis> (green entry, red exit)
    peel/<axis>/fill          Points3D per step: the cells (solid) or shell particles filled by
                              the intervals closed within the first k+1 layers, along <axis>
    log                       TextLog, static: what was voxelized and the mesh repairs

Timeline `layer` (sequence): step k = depth layer k (0 nearest the ray origin). The blueprint
shows the mesh with the particles, and a tab per axis with the mesh and that axis's peel.
"""
import numpy as np

from hetflow.errors import RecordingError

from . import depth_peel

ENTRY_COLOR, EXIT_COLOR = [60, 200, 80], [230, 50, 50]
FILL_COLOR = [90, 140, 255]
MESH_ALBEDO = [0.8, 0.8, 0.85, 0.35]
UP = {"x": "RIGHT_HAND_X_UP", "y": "RIGHT_HAND_Y_UP", "z": "RIGHT_HAND_Z_UP"}


def peel_steps(mesh, asset, axis):
    """[(hits (M,3), entry? (M,) bool, fill (F,3))] per depth layer along `axis` (0, 1, 2):
    the layer's crossings and everything the pairing closes within the first k+1 layers."""
    tri_m = np.asarray(mesh.triangles, dtype=np.float64)
    tri_ids = np.asarray(mesh.faces, dtype=np.int64)
    lattice = depth_peel.lattice_around(np.asarray(mesh.bounds, np.float64), asset.pitch_m)
    ray, depth, sign = depth_peel.cast_layers(tri_m, tri_ids, lattice, axis)
    rank = depth_peel.layer_rank(ray, depth)
    steps = []
    for k in range(int(rank.max()) + 1 if len(rank) else 0):
        now, upto = rank == k, rank <= k
        r, start, end, _ = depth_peel.pair_layers(ray[upto], depth[upto], sign[upto],
                                                  asset.pairing)
        if asset.mode == "solid":
            keys = depth_peel.solid_cells(r, start, end, lattice, axis)
            fill = lattice.centres_m(lattice.unkey(np.unique(keys)))
        else:
            fill = depth_peel.shell_points(r, start, end, lattice, axis, asset.radius_m)
        steps.append((depth_peel.hit_points(ray[now], depth[now], lattice, axis),
                      sign[now] > 0, fill))
    return steps


def blueprint(axes):
    import rerun.blueprint as rrb
    main = rrb.Spatial3DView(origin="/", name="mesh and particles",
                             contents=["+ /mesh", "+ /particles"])
    peels = [rrb.Spatial3DView(origin="/", name=f"peel {a}", contents=["+ /mesh",
                                                                      f"+ /peel/{a}/**"])
             for a in axes]
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(main, rrb.Tabs(*peels)),
                                      rrb.TextLogView(origin="/log", name="voxelize"),
                                      row_shares=[4, 1]), collapse_panels=True)


def record(path, mesh, asset, notes=(), up="z"):
    """Write the recording; `mesh` is the prepared mesh the asset was made from."""
    try:
        import rerun as rr
    except ImportError as exc:
        raise RecordingError("--record needs rerun-sdk (pip install rerun-sdk)") from exc
    from hetflow.tools.voxelize import vertex_normals
    axes = [a for a in asset.axes.split(",") if a]
    try:
        rec = rr.RecordingStream("hetflow_voxelize")
        rec.set_sinks(rr.FileSink(str(path)), default_blueprint=blueprint(axes))
        rec.log("/", getattr(rr.ViewCoordinates, UP[up]), static=True)
        rec.log("mesh", rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, np.float32),
                                  triangle_indices=np.asarray(mesh.faces, np.uint32),
                                  vertex_normals=vertex_normals(mesh),
                                  albedo_factor=MESH_ALBEDO), static=True)
        centres = asset.centres_body_m + asset.com_mesh_m.astype(np.float32)
        radius = np.float32(asset.radius_m)
        rec.log("particles", rr.Points3D(centres, radii=radius), static=True)
        lines = [f"{asset.count} particles, radius {asset.radius_m:.6g}, {asset.mode}, axes "
                 f"{asset.axes}, pairing {asset.pairing}, combine {asset.combine}"]
        rec.log("log", rr.TextLog("\n".join(lines + list(notes))), static=True)
        for name in axes:
            for k, (hits, entry, fill) in enumerate(peel_steps(mesh, asset, "xyz".index(name))):
                rec.set_time("layer", sequence=k)
                colors = np.where(entry[:, None], ENTRY_COLOR, EXIT_COLOR).astype(np.uint8)
                rec.log(f"peel/{name}/layer", rr.Points3D(hits, radii=0.5 * radius,
                                                         colors=colors))
                rec.log(f"peel/{name}/fill", rr.Points3D(fill, radii=0.8 * radius,
                                                        colors=[FILL_COLOR]))
        rec.flush()
        rec.disconnect()
    except (RuntimeError, OSError, ValueError) as exc:
        raise RecordingError(f"cannot write Rerun recording {path}: {exc}") from exc
