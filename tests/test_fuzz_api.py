"""Fuzz (hypothesis) of the public API's parameter sets, world entry points and shapes:
typed errors only, no hangs, no silent garbage (targets in tools/bench_fuzz.py; `hetflow
bench fuzz` runs them with many more examples)."""
from hetflow.tools.bench_fuzz import fuzz_test

test_fuzz_params = fuzz_test("params", 300)
test_fuzz_water = fuzz_test("water", 200)
test_fuzz_world_entry_points = fuzz_test("world", 250)
test_fuzz_shapes = fuzz_test("shapes", 250)
