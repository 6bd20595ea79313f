"""Fuzz (hypothesis) of every scene's options, built (not stepped) under a small memory
limit: typed errors only, no hangs, the counts and values asked for (tools/bench_fuzz.py)."""
from hetflow.tools.bench_fuzz import fuzz_test

test_fuzz_scene_options = fuzz_test("scenes", 300)
test_fuzz_paper_scene_options = fuzz_test("paper_scenes", 25)  # ~0.5 s a build
