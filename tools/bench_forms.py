"""`hetflow bench forms`: the CPU cost of the algorithms a system could use on both devices
(issue 13: one algorithm per system, the fastest overall, CPU within 10% of today's), timed
on one state in one process, alternating, medians.

--sph N     SPH density + forces at N fluid particles: the CPU's neighbour-list passes
            (density_list_cpu + forces_list_cpu) vs the cell-scan gathers the CUDA kernels
            use (density_cpu + forces_cpu: poly6_sum_at, force_sum_at).
--bodies N  broad-phase R flags of N bodies on a jittered lattice (pitch 1.6 radii): the
            CPU's sweep and prune (pairs + flags), the CUDA form on the CPU (every body
            scans all others until its first hit, prange), and a candidate for both
            devices, a uniform body hash grid (cell = 2 x the largest bound, <= 27 cells
            per body, rigidgrid's hash)."""
import json
import time

import numpy as np


def add_bench_cli(bench_sub):
    p = bench_sub.add_parser("forms", help="CPU cost of alternative algorithms (issue 13)")
    p.add_argument("--sph", type=int, default=0, help="fluid particles (0: skip)")
    p.add_argument("--bodies", type=int, default=0, help="bodies (0: skip)")
    p.add_argument("--reps", type=int, default=8, help="alternating repetitions")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _alternate(forms, reps):
    times = {k: [] for k in forms}
    for r in range(reps):
        order = list(forms.items()) if r % 2 == 0 else list(forms.items())[::-1]
        for name, fn in order:
            t0 = time.perf_counter()
            fn()
            times[name].append(1e3 * (time.perf_counter() - t0))
    return {k: float(np.median(v)) for k, v in times.items()}


def sph_forms(n, reps):
    from hetflow.scenes.fluid import fluid_block
    from hetflow.systems import integrate, sph
    world = fluid_block(particles=n, backend="cpu")
    dt = world.loop.stable_dt(0.0) * 0.5
    for _ in range(3):
        world.loop._advance(dt)
    f = world.fluid
    x, v = f["x"].host, f["v"].host
    rho, p, a = f["rho"].host.copy(), f["p"].host.copy(), np.empty_like(f["a"].host)
    cs, gf, gi = sph._grid_args(world)
    mat, step = world.material, integrate.step_constants(world, dt)
    nl = sph.NeighbourList()
    nl.ensure(len(x))

    def listed():
        sph.density_list_cpu(x, cs, gf, gi, mat, rho, p, nl.nbr, nl.count)
        sph.forces_list_cpu(x, v, rho, p, nl.nbr, nl.count, mat, step, a)

    def scanned():
        sph.density_cpu(x, cs, gf, gi, mat, rho, p)
        sph.forces_cpu(x, v, rho, p, cs, gf, gi, mat, step, a)
    listed()
    rho_list = rho.copy()
    scanned()
    ms = _alternate({"list": listed, "cell_scan": scanned}, reps)
    return {"particles": len(x), "ms": ms, "cell_scan_over_list": ms["cell_scan"] / ms["list"],
            "rho_rel_diff": float(np.abs(rho - rho_list).max() / rho.max())}


def _body_kernels():
    import numba
    from numba import prange
    from hetflow.schema import BODY_R
    from hetflow.systems import broadphase as bp, rigidgrid as rg

    @numba.njit(parallel=True, fastmath=True)
    def all_pairs_flags(lo, hi, flags):
        n = lo.shape[0]
        for b in prange(n):
            for j in range(n):
                if j != b and bp.overlaps(lo, hi, b, lo, hi, j):
                    flags[b] |= BODY_R
                    break

    @numba.njit(parallel=True, fastmath=True)
    def grid_keys(x, inv, mask, key):
        for b in prange(x.shape[0]):
            key[b] = rg.hash_cell(rg.cell_of(x[b, 0], inv), rg.cell_of(x[b, 1], inv),
                                  rg.cell_of(x[b, 2], inv), mask)

    @numba.njit(parallel=True, fastmath=True)
    def grid_flags(lo, hi, x, bound, rmax, order, start, inv, mask, flags):
        for b in prange(x.shape[0]):
            x0, x1, y0, ny, z0, rows = rg.hash_rows(x[b, 0], x[b, 1], x[b, 2],
                                                    bound[b] + rmax, inv)
            for r in range(rows):
                cy, cz = y0 + r % ny, z0 + r // ny
                for cx in range(x0, x1 + 1):
                    h = rg.hash_cell(cx, cy, cz, mask)
                    for s in range(start[h], start[h + 1]):
                        j = order[s]
                        if (j != b and rg.same_cell(x[j, 0], x[j, 1], x[j, 2], inv, cx, cy, cz)
                                and bp.overlaps(lo, hi, b, lo, hi, j)):
                            flags[b] |= BODY_R
    return all_pairs_flags, grid_keys, grid_flags


def body_forms(n, reps):
    from hetflow.systems import broadphase as bp, grid, rigidgrid as rg
    all_pairs_flags, grid_keys, grid_flags = _body_kernels()
    rng = np.random.default_rng(1)
    side = int(np.ceil(n ** (1 / 3)))
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:n]
    x = (g * 1.6 + rng.uniform(-0.35, 0.35, (n, 3))).astype(np.float32)
    r = np.full(n, 0.5, np.float32)
    lo, hi = x - r[:, None], x + r[:, None]
    none = np.zeros((0, 3), np.float32)
    out = {}

    def sweep():
        out["sweep"] = np.zeros(n, np.int32)
        bp.sweep_and_prune(lo, hi, none, none, none, none, True, out["sweep"])

    def all_pairs():
        out["all_pairs"] = np.zeros(n, np.int32)
        all_pairs_flags(lo, hi, out["all_pairs"])

    def body_grid():
        out["grid"] = np.zeros(n, np.int32)
        rmax = float(r.max())
        inv, nb = np.float32(0.5 / rmax), rg.bucket_count(n)
        key, order, start = np.empty(n, np.int32), np.empty(n, np.int32), np.empty(nb + 1,
                                                                                     np.int32)
        grid_keys(x, inv, nb - 1, key)
        grid.counting_sort_cpu(key, start, order)
        grid_flags(lo, hi, x, r, np.float32(rmax), order, start, inv, nb - 1, out["grid"])
    ms = _alternate({"sweep": sweep, "all_pairs": all_pairs, "grid": body_grid}, reps)
    same = all((out[k] == out["sweep"]).all() for k in ("all_pairs", "grid"))
    return {"bodies": n, "ms": ms, "flags_equal": bool(same),
            "all_pairs_over_sweep": ms["all_pairs"] / ms["sweep"],
            "grid_over_sweep": ms["grid"] / ms["sweep"]}


def run(args):
    out = {"bench": "forms", "reps": args.reps}
    if args.sph:
        sph_forms(args.sph, 1)  # compile
        out["sph"] = sph_forms(args.sph, args.reps)
    if args.bodies:
        body_forms(min(args.bodies, 64), 1)  # compile
        out["bodies"] = body_forms(args.bodies, args.reps)
    if args.json:
        print(json.dumps(out))
        return
    for k, v in out.items():
        print(k, v)
