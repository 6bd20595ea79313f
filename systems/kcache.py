"""Kernels cached on disk, so that a game compiles each kernel once per machine, not per start.

numba's own `cache=True` cannot serve hetflow as it is: the physics is made by factories
(`build(jit)`, jit.py) whose functions reach the kernels as closure cells, and numba keys a
closure by pickling its cells, which holds a per-process id for each dispatcher (so it never
hits); it also watches only the kernel's own file, though a kernel inlines physics from other
files. This module keeps numba's cache files (index + data, written by temp file and rename,
so two processes starting at once can both write) and replaces three things:

- the key: the kernel's signature and target, plus a digest of its closure and of the global
  values it freezes, where a dispatcher counts as its name, options and own closure (stable
  across processes; two builds of one source differ by their options, e.g. fastmath);
- the freshness: the key also holds the bytes of every source file the kernel reaches (its
  own, those of the physics functions in its closure and globals, the hetflow modules it
  names), so an edit recompiles exactly the kernels that could see it;
- the place: one folder per version of numba, numba-cuda, numpy, Python and of the compile
  configuration (jit.py, KEY_SCHEME), under $NUMBA_CACHE_DIR if set, else
  $XDG_CACHE_HOME/hetflow/kernels (~/.cache/hetflow/kernels). Nothing stale is ever read.

First-run compiles are announced on stderr (`announce`), one line per kernel.

Rounding: the machine code of a fastmath kernel depends on how it got into the process (the
kernels compiled before it; loaded from here, it is not the code its compiling process ran),
so a compiling run and the cached runs after it differ in last bits (docs/physics.md,
rounding and reproducibility); processes that load every kernel from here are bit-identical.
"""
import contextlib
import hashlib
import os
import sys
import time
import types
from pathlib import Path

import numba
import numpy as np

SYSTEMS_DIR = Path(__file__).resolve().parent
# The compile configuration every kernel shares (the decorators' options): in every key.
CONFIG_FILES = ("jit.py",)
KEY_SCHEME = 3  # bump when the key below changes meaning
_registered = []      # every cached dispatcher, for the compile count
_compiled = {"count": 0, "seconds": 0.0, "announced": False, "started": 0, "open": 0,
             "line": None}  # line: the compile whose "..." line is the last one written


def _numba_cuda_version():
    try:
        import numba_cuda
        return numba_cuda.__version__
    except ImportError:  # pragma: no cover - numba-cuda is a dependency
        return "none"


_file_digests = {}
# Source files changed on disk after this process started: the code it imported may be the
# old one while the bytes a key is made of are the new ones, so nothing compiled here is
# saved, and such a file's digest matches no other process's (no stale code is loaded).
_STARTED_NS = time.time_ns()
_edited = set()


def file_digest(path) -> bytes:
    """sha256 of a source file's bytes (read once per process); a file edited since the
    process started gets a digest of its own (see _edited)."""
    path = str(path)
    if path not in _file_digests:
        try:
            p = Path(path)
            if p.stat().st_mtime_ns > _STARTED_NS:
                _edited.add(path)
                _file_digests[path] = f"edited while pid {os.getpid()} ran".encode()
            else:
                _file_digests[path] = hashlib.sha256(p.read_bytes()).digest()
        except OSError:  # no source file (frozen, interactive): never equal to a real one
            _file_digests[path] = b"no source " + path.encode()
    return _file_digests[path]


_digest = None


def source_digest() -> str:
    """sha256 (hex, 16 chars) of what every kernel depends on: the compiler and library
    versions and the compile configuration (CONFIG_FILES). Each kernel's key adds the source
    files it reaches (function_digest)."""
    global _digest
    if _digest is None:
        h = hashlib.sha256()
        for name in CONFIG_FILES:
            h.update(name.encode() + file_digest(SYSTEMS_DIR / name))
        h.update(f"key {KEY_SCHEME} numba {numba.__version__} numba-cuda "
                 f"{_numba_cuda_version()} numpy {np.__version__} "
                 f"python {sys.version_info[:3]}".encode())
        _digest = h.hexdigest()[:16]
    return _digest


def cache_root() -> Path:
    """$NUMBA_CACHE_DIR, else the per-user cache folder."""
    if numba.config.CACHE_DIR:
        return Path(numba.config.CACHE_DIR)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hetflow" / "kernels"


def cache_dir() -> Path:
    import hetflow
    return cache_root() / f"hetflow-{hetflow.__version__}-{source_digest()}"


# --- the key -------------------------------------------------------------------------------
def _value_digest(value, h, seen):
    """Feed a stable description of a value a kernel captures into hash `h`."""
    if isinstance(value, (bool, int, float, complex, str, bytes, type(None))):
        h.update(repr((type(value).__name__, value)).encode())
    elif isinstance(value, np.generic):
        h.update(f"{value.dtype.str}:{value!r}".encode())
    elif isinstance(value, np.ndarray):
        h.update(f"{value.dtype.str}{value.shape}".encode() + value.tobytes())
    elif isinstance(value, (tuple, list)):
        h.update(f"{type(value).__name__}{len(value)}(".encode())
        for item in value:
            _value_digest(item, h, seen)
        h.update(b")")
    elif isinstance(value, types.ModuleType):
        h.update(f"module {value.__name__}".encode())
        if _ours(value) and getattr(value, "__file__", None):
            h.update(file_digest(value.__file__))
    elif isinstance(value, type):
        h.update(f"type {value.__module__}.{value.__qualname__}".encode())
    elif hasattr(value, "py_func"):  # a numba dispatcher (CPU or CUDA, device or kernel)
        options = getattr(value, "targetoptions", {})
        h.update(f"dispatcher {type(value).__name__} {sorted(options.items())!r}".encode())
        function_digest(value.py_func, h, seen)
    elif isinstance(value, types.FunctionType):
        function_digest(value, h, seen)
    else:  # anything else: its type, and its repr unless that is an address (an object
        # numba cannot freeze into a kernel, named by an attribute that shares its name)
        text = repr(value)
        h.update(f"{type(value).__module__}.{type(value).__qualname__}".encode())
        if " at 0x" not in text:
            h.update(text.encode())


def function_digest(fn, h, seen):
    """A function's identity (file name, line, name), the bytes of its source file, its
    closure cells and the globals it names (for a hetflow module named in it, the module's
    file and the attributes the function names). The file's name, not its path: a wheel
    install and a source checkout of the same sources share their kernels."""
    code = fn.__code__
    ident = (Path(code.co_filename).name, code.co_firstlineno, fn.__qualname__)
    h.update(repr(ident).encode())
    if ident in seen:
        return
    seen.add(ident)
    h.update(file_digest(code.co_filename))
    for cell in fn.__closure__ or ():
        _value_digest(cell.cell_contents, h, seen)
    names = sorted(_names(code))
    for name in names:
        if name in fn.__globals__:
            value = fn.__globals__[name]
            h.update(name.encode())
            _value_digest(value, h, seen)
            if _ours(value):  # e.g. `grid.linear_cell` or `sph.M_H` inside a kernel
                for attr in names:
                    if hasattr(value, attr):
                        h.update(f"{name}.{attr}".encode())
                        _value_digest(getattr(value, attr), h, seen)


def _ours(value) -> bool:
    """A hetflow module (its source can change under a kernel that names it)."""
    return isinstance(value, types.ModuleType) and value.__name__.startswith("hetflow")


def _names(code):
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _names(const)
    return names


def closure_key(py_func) -> str:
    h = hashlib.sha256()
    function_digest(py_func, h, set())
    return h.hexdigest()


# --- the cache classes ---------------------------------------------------------------------
def _locator_class(base):
    class HetflowLocator(base):
        """Every kernel in cache_dir(); the index is fresh while the versions are the same
        (each entry's key carries its own sources)."""
        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return str(cache_dir())

        def get_source_stamp(self):
            return source_digest()

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self
    return HetflowLocator


def _cache_class(cache_base, impl_base, locator_base):
    class Impl(impl_base):
        _locator_classes = [_locator_class(locator_base)]

    class HetflowCache(cache_base):
        _impl_class = Impl

        def __init__(self, py_func):
            super().__init__(py_func)
            self._cache_file.save = types.MethodType(_save_keyed, self._cache_file)

        def _index_key(self, sig, codegen):
            key = (sig, codegen.magic_tuple(), closure_key(self._py_func),
                   getattr(self, "options_key", ""))
            launch = getattr(self, "_launch_config_key", None)  # numba-cuda's, when it sets one
            return key if launch is None else key + (("launch_config", launch),)

        def load_overload(self, sig, target_context):
            data = super().load_overload(sig, target_context)
            if data is None:
                self._started = time.perf_counter()
                self._number = announce_compile(self._py_func.__name__)
            return data

        def save_overload(self, sig, data):
            if not _edited:  # else its key may not describe the code (see _edited)
                super().save_overload(sig, data)
            started = getattr(self, "_started", None)
            if started is not None:
                finish_compile(self._py_func.__name__, time.perf_counter() - started,
                               self._number)
                self._started = None
    return HetflowCache


def _save_keyed(cache_file, key, data):
    """numba's IndexDataCacheFile.save, with the data file named by the key's digest
    instead of the first free ordinal: numba's naming lets two processes that compile the
    same kernel from different sources at once (two checkouts, an edit mid-run) both take
    ordinal 1, so an index entry could name the other's code. A digest name is written only
    by processes holding that key, i.e. the same code. Data first, then the index: an
    entry never names a file that is not there yet (both writes are temp + rename)."""
    name = cache_file._data_name(int(hashlib.sha256(repr(key).encode()).hexdigest()[:15], 16))
    cache_file._save_data(name, data)
    with _folder_lock(cache_file._cache_path):  # read-modify-write: see _folder_lock
        overloads = cache_file._load_index()
        if overloads.get(key) != name:
            overloads[key] = name
            cache_file._save_index(overloads)


@contextlib.contextmanager
def _folder_lock(folder):
    """An exclusive lock on the cache folder (flock on its `index.lock`) while an index is
    read, extended and written back: one index holds every variant of a kernel (targets,
    signatures), and two processes adding different ones at once (parallel test workers)
    would otherwise each write back the index they read, losing the other's entry (only a
    recompile later, never a wrong load). Where flock is missing (Windows) or the lock
    file cannot be made, the update runs unlocked as numba's own does."""
    try:
        import fcntl
        fd = os.open(os.path.join(folder, "index.lock"), os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


_classes = {}


def _cpu_cache_class():
    if "cpu" not in _classes:
        from numba.core import caching
        _classes["cpu"] = _cache_class(caching.FunctionCache, caching.CompileResultCacheImpl,
                                       caching._CacheLocator)
    return _classes["cpu"]


def _cuda_cache_class():
    if "cuda" not in _classes:
        from numba.cuda import dispatcher
        from numba.cuda.core import caching
        _classes["cuda"] = _cache_class(dispatcher.CUDACache, dispatcher.CUDACacheImpl,
                                        caching._CacheLocator)
    return _classes["cuda"]


def enabled() -> bool:
    """Off with HETFLOW_KERNEL_CACHE=0 (or numba's NUMBA_DISABLE_JIT)."""
    return os.environ.get("HETFLOW_KERNEL_CACHE", "1").strip().lower() not in ("0", "off",
                                                                            "false")


def on_disk(dispatcher, target="cpu"):
    """Give a CPU (`numba.njit`) or CUDA (`cuda.jit`) kernel the disk cache; returns it.
    Under the CUDA simulator (no compiled code) and with the cache off it is returned as is.
    A cache folder that cannot be written leaves the kernel uncached, with one warning."""
    if not enabled() or not hasattr(dispatcher, "_cache"):
        return dispatcher
    cls = _cuda_cache_class() if target == "cuda" else _cpu_cache_class()
    try:
        dispatcher._cache = cls(dispatcher.py_func)
        # its own options (fastmath, max_registers) are part of what it compiles to
        dispatcher._cache.options_key = repr(sorted(dispatcher.targetoptions.items()))
    except RuntimeError as exc:  # numba: no locator (the folder is not writable)
        _warn_once(f"hetflow: kernel cache off ({cache_dir()} is not writable: {exc}); "
                   "set NUMBA_CACHE_DIR to a writable folder")
        return dispatcher
    _registered.append(dispatcher)
    return dispatcher


_warned = set()


def _warn_once(text):
    if text not in _warned:
        _warned.add(text)
        print(text, file=sys.stderr, flush=True)


def quiet() -> bool:
    return os.environ.get("HETFLOW_QUIET_COMPILE", "0") == "1"


def announce_compile(name):
    """Say on stderr that kernel `name` compiles; returns its number for finish_compile.
    A kernel may compile the kernels it calls inside its own compile (numba compiles a
    called dispatcher on first use): the open line is ended first, so each gets a line."""
    if not _compiled["announced"]:
        _compiled["announced"] = True
        if not quiet():
            print(f"hetflow: compiling kernels for this machine, first run only (later "
                  f"starts load them from {cache_dir()})", file=sys.stderr, flush=True)
    _compiled["started"] += 1
    _compiled["open"] += 1
    number = _compiled["started"]
    if not quiet():
        if _compiled["line"] is not None:  # an outer kernel's line waits for its time
            print(file=sys.stderr)
        print(f"hetflow:   [{number}] {name} ...", end="", file=sys.stderr, flush=True)
    _compiled["line"] = number
    return number


def finish_compile(name, seconds, number):
    """Kernel `number` (announce_compile's) compiled in `seconds`; only the outermost
    compile's seconds count in compile_s (a nested one's are inside them)."""
    _compiled["count"] += 1
    _compiled["open"] -= 1
    if _compiled["open"] == 0:
        _compiled["seconds"] += seconds
    if not quiet():
        if _compiled["line"] == number:
            print(f" {seconds:.1f} s", file=sys.stderr, flush=True)
        else:  # kernels it called were announced since: its own line again
            print(f"hetflow:   [{number}] {name} done {seconds:.1f} s", file=sys.stderr,
                  flush=True)
    _compiled["line"] = None


def folders() -> list:
    """Every hetflow kernel folder under cache_root() (this version's and older ones)."""
    root = cache_root()
    return sorted(root.glob("hetflow-*")) if root.is_dir() else []


def describe() -> dict:
    """What is cached: the folder in use, and files and bytes per hetflow kernel folder."""
    out = {"root": str(cache_root()), "in_use": str(cache_dir()), "enabled": enabled(),
           "folders": []}
    for folder in folders():
        files = [f for f in folder.iterdir() if f.is_file()]
        out["folders"].append({"path": str(folder), "files": len(files),
                               "bytes": sum(f.stat().st_size for f in files)})
    return out


def clear() -> int:
    """Remove every hetflow kernel folder (numba's own caches under NUMBA_CACHE_DIR stay);
    the next start compiles again. Returns the number of folders removed."""
    import shutil
    removed = folders()
    for folder in removed:
        shutil.rmtree(folder)
    return len(removed)


def compile_count() -> int:
    """Kernels compiled (cache misses) in this process so far."""
    return _compiled["count"]


def compile_stats() -> dict:
    """Kernels compiled (cache misses) in this process and the seconds they took."""
    return {"compiled": _compiled["count"], "compile_s": round(_compiled["seconds"], 3),
            "registered": len(_registered), "cache_dir": str(cache_dir())}
