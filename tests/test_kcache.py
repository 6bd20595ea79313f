"""The kernel cache on disk (systems/kcache.py): a second process loads what the first
compiled, a source or compiler change compiles anew, two processes may start at once, and the
first run says on stderr that it compiles.

Each case runs hetflow in child processes over a copy of engine/ and systems/ (a plain source
tree on PYTHONPATH) and its own NUMBA_CACHE_DIR, with a small serial kernel (the counting
sort) so that a compile costs about a second."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import pytest

from hetflow.systems import kcache

ROOT = Path(__file__).resolve().parent.parent

CHILD = """
import json, numpy as np
from hetflow.systems import grid, kcache
cell_of = np.array([2, 0, 1, 2, 0], np.int32)
start, order = np.zeros(4, np.int32), np.zeros(5, np.int32)
grid.counting_sort_cpu(cell_of, start, order)
hits = sum(grid.counting_sort_cpu.stats.cache_hits.values())
print(json.dumps({"order": order.tolist(), "hits": hits, **kcache.compile_stats()}))
"""


@pytest.fixture()
def tree(tmp_path):
    """(PYTHONPATH entry, source copy) of a private hetflow source tree."""
    src = tmp_path / "tree"
    for name in ("engine", "systems"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "pp").mkdir()
    (tmp_path / "pp" / "hetflow").symlink_to(src / "engine")
    return tmp_path / "pp", src


def start(pythonpath, cache, wait=True):
    env = dict(os.environ, PYTHONPATH=str(pythonpath), NUMBA_CACHE_DIR=str(cache))
    env.pop("HETFLOW_QUIET_COMPILE", None)
    env.pop("HETFLOW_KERNEL_CACHE", None)
    proc = subprocess.Popen([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    return finish(proc) if wait else proc


def finish(proc):
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["order"] == [1, 4, 2, 0, 3]  # the kernel ran right, compiled or loaded
    result["stderr"] = err
    return result


def test_second_process_loads_what_the_first_compiled(tree, tmp_path):
    cold = start(tree[0], tmp_path / "cache")
    assert cold["compiled"] >= 1 and cold["hits"] == 0
    assert "compiling kernels for this machine, first run only" in cold["stderr"]
    assert "counting_sort_cpu" in cold["stderr"]
    warm = start(tree[0], tmp_path / "cache")
    assert warm["compiled"] == 0 and warm["hits"] == 1
    assert "compiling" not in warm["stderr"]
    assert Path(warm["cache_dir"]).parent == tmp_path / "cache"


def test_a_source_change_compiles_the_kernels_that_reach_it(tree, tmp_path):
    first = start(tree[0], tmp_path / "cache")
    sph_py = tree[1] / "systems" / "sph.py"  # the counting sort does not reach sph.py
    sph_py.write_text(sph_py.read_text() + "\n# an edit in another kernel's source\n")
    assert start(tree[0], tmp_path / "cache")["hits"] == 1
    grid_py = tree[1] / "systems" / "grid.py"  # ... but lives in grid.py
    grid_py.write_text(grid_py.read_text() + "\n# an edit in the kernel's own file\n")
    second = start(tree[0], tmp_path / "cache")
    assert second["cache_dir"] == first["cache_dir"]
    assert second["compiled"] >= 1 and second["hits"] == 0
    jit_py = tree[1] / "systems" / "jit.py"  # the compile options: every kernel, new folder
    jit_py.write_text(jit_py.read_text() + "\n# an edit in the compile configuration\n")
    third = start(tree[0], tmp_path / "cache")
    assert third["cache_dir"] != first["cache_dir"] and third["compiled"] >= 1


def test_key_covers_the_files_a_kernel_reaches():
    """A boundary kernel inlines physics built in boundary.py from grid.py's and sph.py's
    functions: every such file is in its key."""
    import hashlib
    from hetflow.systems import boundary
    seen = set()
    kcache.function_digest(_a_kernel_of(boundary).py_func, hashlib.sha256(), seen)
    assert {"boundary.py", "grid.py"} <= {ident[0] for ident in seen}


def test_two_processes_starting_at_once_share_the_cache(tree, tmp_path):
    procs = [start(tree[0], tmp_path / "cache", wait=False) for _ in range(2)]
    results = [finish(p) for p in procs]
    assert all(r["compiled"] + r["hits"] >= 1 for r in results)
    third = start(tree[0], tmp_path / "cache")
    assert third["compiled"] == 0 and third["hits"] == 1
    leftovers = [p.name for p in Path(third["cache_dir"]).iterdir() if ".tmp." in p.name]
    assert not leftovers  # every write went through its temporary and a rename


NESTED = """
import numba
from hetflow.systems import kcache
def _inner(x):
    return x + 1
inner = kcache.on_disk(numba.njit(_inner))
def _outer(x):
    return inner(x) * 2
outer = kcache.on_disk(numba.njit(_outer))
"""


def test_a_kernel_compiling_the_kernels_it_calls_gets_a_line_each(tmp_path):
    """numba compiles a called kernel inside its caller's compile: the progress lines stay
    whole (the caller's own line again with its time after the callee's), numbered apart,
    and compile_s counts the outer compile's seconds once."""
    (tmp_path / "nested_kernels.py").write_text(NESTED)
    env = dict(os.environ, PYTHONPATH=str(tmp_path), NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("HETFLOW_QUIET_COMPILE", None)
    env.pop("HETFLOW_KERNEL_CACHE", None)
    code = ("import json, nested_kernels as n; from hetflow.systems import kcache; "
            "print(json.dumps([n.outer(3), kcache.compile_stats()]))")
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    value, stats = json.loads(proc.stdout.strip().splitlines()[-1])
    assert value == 8 and stats["compiled"] == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("hetflow:   [")]
    assert lines[0] == "hetflow:   [1] _outer ..."
    assert lines[1].startswith("hetflow:   [2] _inner ... ") and lines[1].endswith(" s")
    assert lines[2].startswith("hetflow:   [1] _outer done ") and lines[2].endswith(" s")
    inner_s, outer_s = float(lines[1].split()[-2]), float(lines[2].split()[-2])
    assert inner_s <= outer_s + 0.05 and stats["compile_s"] <= outer_s + 0.05


def test_key_is_stable_across_processes_and_tells_builds_apart():
    """numba's own closure key pickles dispatchers with a per-process id: never a hit."""
    probe = ("from hetflow.systems import dem, kcache; "
             "print(kcache.closure_key(dem.rigid_contacts_cpu.py_func))")
    keys = {subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                           check=True).stdout.strip() for _ in range(2)}
    assert len(keys) == 1
    from hetflow.systems import jit
    from hetflow.systems.grid import build

    def kernel_over(target):  # one source, two builds of the physics it calls
        cell_coords = jit.for_target(build, target)[1]

        def kernel(x, grid_f, grid_i):
            return cell_coords(x[0], x[1], x[2], grid_f, grid_i)
        return kernel
    fast, exact = kernel_over("cpu"), kernel_over("cpu_exact")
    assert kcache.closure_key(fast) != kcache.closure_key(exact)  # fastmath on / off
    assert kcache.closure_key(fast) == kcache.closure_key(kernel_over("cpu"))


def test_a_kernels_own_options_are_part_of_its_key():
    """Two kernels of one source built with other options (fastmath, a register cap) never
    share a cache entry: the options are in the index key."""
    def kernel(a):
        a[0] = 1.0
    made = [kcache.on_disk(numba.njit(**options)(kernel), "cpu")
            for options in ({}, {"fastmath": True}, {"fastmath": True})]
    keys = [k._cache.options_key for k in made]
    assert keys[0] != keys[1] and keys[1] == keys[2]
    sig = numba.types.void(numba.types.float64[:])
    index = [k._cache._index_key(sig, k.targetctx.codegen()) for k in made[:2]]
    assert index[0] != index[1]


def _a_kernel_of(module):
    return next(v for v in vars(module).values()
                if hasattr(v, "py_func") and v in kcache._registered)


def test_digest_follows_the_compiler_version(monkeypatch):
    before = kcache.source_digest()
    monkeypatch.setattr(kcache, "_digest", None)
    monkeypatch.setattr(numba, "__version__", numba.__version__ + ".post-test")
    assert kcache.source_digest() != before


def test_cache_folder_from_numba_cache_dir_else_per_user(monkeypatch, tmp_path):
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "nb"))
    assert kcache.cache_root() == tmp_path / "nb"
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert kcache.cache_root() == tmp_path / "xdg" / "hetflow" / "kernels"


def test_cache_command_lists_and_clears(monkeypatch, tmp_path, capsys):
    from hetflow.cli import main
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "nb"))
    folder = kcache.cache_dir()
    folder.mkdir(parents=True)
    (folder / "k.nbi").write_bytes(b"x" * 100)
    (tmp_path / "nb" / "numba_own").mkdir()  # numba's own caches there are not ours
    assert main(["cache", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert found["folders"] == [{"path": str(folder), "files": 1, "bytes": 100}]
    assert main(["cache", "--clear"]) == 0
    assert "removed 1 folder" in capsys.readouterr().out
    assert not folder.exists() and (tmp_path / "nb" / "numba_own").is_dir()


def hetflow_cli(cache, *argv):
    """`hetflow ARGV --json` in a child process over the kernel cache folder `cache`."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), HETFLOW_QUIET_COMPILE="1")
    env.pop("HETFLOW_KERNEL_CACHE", None)
    out = subprocess.run([sys.executable, "-m", "hetflow.cli", *argv, "--json"], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_warm_compiles_ahead_so_every_run_loads_and_runs_alike(tmp_path):
    """`hetflow cache --warm SCENE` compiles what a frame of SCENE launches; later processes
    compile nothing and give bit-identical results (a compiling process may round otherwise:
    docs/physics.md, rounding and reproducibility)."""
    cache = tmp_path / "nb"
    warmed = hetflow_cli(cache, "cache", "--warm", "fluid-block")["warmed"]
    assert warmed[0]["scene"] == "fluid-block" and warmed[0]["compiled"] > 0
    runs = [hetflow_cli(cache, "run", "fluid-block", "--frames", "3") for _ in range(2)]
    assert [r["kernels"]["compiled"] for r in runs] == [0, 0]
    assert runs[0]["stats"] == runs[1]["stats"]


def test_cache_command_refuses_warm_with_clear(capsys):
    from hetflow.cli import main
    assert main(["cache", "--warm", "column", "--clear"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["cache", "--backend", "cpu"]) == 2
    assert main(["cache", "--warm", "no-such-scene"]) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert main(["cache", "--warm", "no-such-file.toml"]) == 2
    assert "no such scene file" in capsys.readouterr().err


def test_data_files_are_named_by_key_so_two_sources_never_share_one(tmp_path):
    """numba names a kernel's data files by the first free ordinal in the index it read, so
    two processes that compile one kernel from different sources at once can both write
    ordinal 1 and an index entry name the other's code (seen as a wrong physics result in
    a test run beside another checkout). kcache names a data file by its key alone: the
    name does not depend on what the index held, so different keys never share a file."""
    import hashlib
    from numba.core.caching import IndexDataCacheFile
    from hetflow.systems import kcache
    a, b = (IndexDataCacheFile(str(tmp_path), "kernel-1.py311", "stamp") for _ in range(2))
    key_a, key_b = ("sig", "sources A"), ("sig", "sources B")
    kcache._save_keyed(b, key_b, "code B")
    kcache._save_keyed(a, key_a, "code A")
    assert a.load(key_a) == "code A" and b.load(key_b) == "code B"
    for key in (key_a, key_b):
        digest = int(hashlib.sha256(repr(key).encode()).hexdigest()[:15], 16)
        assert (tmp_path / f"kernel-1.py311.{digest}.nbc").exists()  # not ordinal 1, 2
    assert len(list(tmp_path.glob("*.nbc"))) == 2


def test_a_source_edited_while_the_process_runs_is_not_trusted(tmp_path, monkeypatch):
    """The code a process imported may predate an edit of its file: such a file's digest
    matches no other process's, and the process saves nothing (kcache._edited)."""
    import hashlib

    from hetflow.systems import kcache
    f = tmp_path / "m.py"
    f.write_text("x = 1\n")
    monkeypatch.setattr(kcache, "_file_digests", {})
    monkeypatch.setattr(kcache, "_edited", set())
    monkeypatch.setattr(kcache, "_STARTED_NS", f.stat().st_mtime_ns + 1)
    assert kcache.file_digest(f) == hashlib.sha256(b"x = 1\n").digest()  # older: trusted
    monkeypatch.setattr(kcache, "_file_digests", {})
    monkeypatch.setattr(kcache, "_STARTED_NS", f.stat().st_mtime_ns - 1)
    assert kcache.file_digest(f) != hashlib.sha256(b"x = 1\n").digest()
    assert str(f) in kcache._edited


SAVER = """
import sys
from numba.core.caching import IndexDataCacheFile
from hetflow.systems import kcache
folder, who, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
index = IndexDataCacheFile(folder, "kernel-1.py311", "stamp")
print("ready", flush=True)
sys.stdin.readline()  # both start saving together
for k in range(n):
    kcache._save_keyed(index, ("sig", who, k), f"code {who} {k}")
"""


def test_two_processes_adding_variants_to_one_index_lose_none(tmp_path):
    """One index file holds every variant of a kernel (targets, signatures): two processes
    adding different variants at once (two test workers compiling) each read, extend and
    write back the index. kcache locks the folder for that, so neither write drops the
    other's entries (unlocked, 10-40 of the 300 were lost here)."""
    from numba.core.caching import IndexDataCacheFile
    n = 150
    procs = [subprocess.Popen([sys.executable, "-c", SAVER, str(tmp_path), who, str(n)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
             for who in ("a", "b")]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    for p in procs:
        p.stdin.write("go\n")
        p.stdin.flush()
    for p in procs:
        p.stdin.close()
        assert p.wait(timeout=300) == 0
    index = IndexDataCacheFile(str(tmp_path), "kernel-1.py311", "stamp")
    for who in ("a", "b"):
        for k in (0, n // 2, n - 1):
            assert index.load(("sig", who, k)) == f"code {who} {k}"
    assert len(index._load_index()) == 2 * n
