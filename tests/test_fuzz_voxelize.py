"""Fuzz (hypothesis) of the voxelizer (radius, options, memory limit, meshes as OBJ text)
and of the asset loader (mutated, truncated and random files): typed errors only, no hangs,
valid results (tools/bench_fuzz.py)."""
from hetflow.tools.bench_fuzz import fuzz_test

test_fuzz_voxelize_mesh = fuzz_test("voxelize", 200)
test_fuzz_voxelize_obj_files = fuzz_test("voxelize_obj", 200)
test_fuzz_asset_loader = fuzz_test("asset", 300)
