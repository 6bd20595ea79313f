"""Hypothesis strategies for the fuzz suite (tools/bench_fuzz.py, tests/test_fuzz_*.py):
hostile values, position arrays, scene options drawn from each scene's declared schema,
meshes as OBJ text and mutated asset files. Needs hypothesis (the `test` extra)."""
import numpy as np
from hypothesis import strategies as st

# Values every number field must answer with a typed error or accept correctly.
ODD_VALUES = (0, -1, 1, 2, 1e39, -1e39, 1e-300, 5e-324, 1e-45, 3.4e38, 3.5e38, 2 ** 63,
              -2 ** 63, 10 ** 30, float("nan"), float("inf"), -float("inf"), np.float32(1.5),
              np.float64(0.25), np.int64(3), np.int32(-2), np.uint8(7), np.float16(2.0),
              np.float64("nan"), np.bool_(True), True, False, None, "", "1", "nan", "cpu",
              b"1", [], [1.0], [1, 2, 3], (0.0, 0.0, 0.0), {}, 1j, np.array(2.0),
              np.array([1.0, 2.0, 3.0]), object())

hostile = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-2 ** 70, max_value=2 ** 70),
    st.sampled_from(ODD_VALUES),
)


def mostly(valid, odd, k=4):
    """`valid` k times as often as `odd` (so multi-argument calls also succeed often);
    st.one_of would not weight repeated branches."""
    return st.sampled_from([True] * k + [False]).flatmap(lambda ok: valid if ok else odd)


def number_in(lo, hi, lo_open=False):
    """Floats in [lo, hi] (open at lo if lo_open), ends and their neighbours included."""
    inner = st.floats(min_value=lo, max_value=hi, exclude_min=lo_open, allow_nan=False)
    return st.one_of(inner, st.sampled_from([hi] + ([] if lo_open else [lo])))


def just_outside(lo, hi):
    return st.sampled_from([lo - abs(lo) * 1e-6 - 1e-9, hi + abs(hi) * 1e-6 + 1e-9, -hi])


def option_value(opt, int_cap=64):
    """Values for one scene option (a dict from scenes.options): mostly valid ones (ints
    capped at int_cap so scenes stay small), the range's ends, just outside, hostile."""
    kind, lo, hi = opt["type"], opt["min"], opt["max"]
    if kind == "float":
        valid = number_in(lo, hi, opt["min_exclusive"])
        edge = just_outside(lo, hi)
    elif kind == "int":
        valid = st.integers(lo, min(hi, max(lo, int_cap)))
        edge = st.sampled_from([lo - 1, hi + 1, hi, float(lo), np.int64(lo)])
    elif kind == "vec3":
        valid = st.tuples(*[number_in(lo, hi)] * 3)
        edge = st.sampled_from([(0, 0), (0, 0, 0, 0), (hi * 2, 0, 0), "0,0,0"])
    elif kind == "bool":
        valid, edge = st.booleans(), st.sampled_from([0, 1, "True"])
    else:  # str choices; the fuzz builds on the CPU only (no device here)
        valid = st.sampled_from([c for c in (opt["choices"] or ()) if c == "cpu"] + [None])
        edge = st.sampled_from(["CPU ", "gpu", "", "cuda:0"])
    return mostly(valid, st.one_of(edge, hostile), k=6)


def scene_options(options, int_cap=64, max_size=4):
    """A dict of some of a scene's options (and now and then one it does not have)."""
    names = [o["name"] for o in options]
    by_name = {o["name"]: o for o in options}
    picked = st.lists(st.sampled_from(names), max_size=max_size, unique=True)

    def values(keys):
        return st.fixed_dictionaries({k: option_value(by_name[k], int_cap) for k in keys})
    chosen = picked.flatmap(values)
    unknown = st.fixed_dictionaries({"no_such_option": hostile})
    return mostly(chosen, unknown, k=6)


@st.composite
def point_arrays(draw, max_rows=12):
    """Position arrays: good (N, 3) float arrays, with NaN/inf/huge entries, wrong shapes,
    other dtypes, nested lists (ragged, with strings or None)."""
    n = draw(st.integers(0, max_rows))
    kind = draw(st.sampled_from(["good"] * 6 + ["odd floats", "shape", "dtype", "list",
                                                "ragged", "scalar"]))
    if kind in ("good", "odd floats"):
        elements = (st.floats(-1.0, 1.0) if kind == "good" else
                    st.floats(allow_nan=True, allow_infinity=True))
        return draw(st.lists(st.tuples(elements, elements, elements), min_size=n,
                             max_size=n).map(lambda rows: np.array(rows, np.float64)
                                             .reshape(-1, 3)))
    if kind == "shape":
        shape = draw(st.sampled_from([(n,), (n, 2), (n, 4), (n, 3, 1), (1, n, 3), ()]))
        return np.zeros(shape)
    if kind == "dtype":
        dtype = draw(st.sampled_from([np.float32, np.float16, np.int8, np.int64, np.uint64,
                                      np.bool_, np.complex64, "U3", object]))
        return np.ones((n, 3)).astype(dtype)
    if kind == "list":
        return [[draw(st.one_of(st.floats(-1, 1), st.sampled_from(ODD_VALUES)))
                 for _ in range(3)] for _ in range(n)]
    if kind == "ragged":
        return [[0.0] * draw(st.integers(0, 4)) for _ in range(n + 1)]
    return draw(hostile)


CUBE_V = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
CUBE_F = [(1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2), (3, 4, 8),
          (3, 8, 7), (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4)]  # outward, 1-based


@st.composite
def cube_obj(draw):
    """A closed cube as OBJ (scaled, moved), now and then spoilt: a face dropped, one
    flipped, a vertex moved to NaN/inf or onto another, a face repeated."""
    scale = draw(st.one_of(st.floats(0.05, 5.0), st.sampled_from([1e-12, 1e12, 0.0])))
    shift = draw(st.floats(-10, 10))
    vs = [tuple(shift + scale * c for c in v) for v in CUBE_V]
    fs = list(CUBE_F)
    spoil = draw(st.sampled_from(["none"] * 4 + ["drop", "flip", "nan", "weld", "repeat"]))
    k = draw(st.integers(0, 7))
    if spoil == "drop":
        fs.pop(k)
    elif spoil == "flip":
        fs[k] = fs[k][::-1]
    elif spoil == "nan":
        vs[k] = (draw(st.sampled_from([float("nan"), float("inf")])), 0.0, 0.0)
    elif spoil == "weld":
        vs[k] = vs[(k + 1) % 8]
    elif spoil == "repeat":
        fs.append(fs[k])
    return "\n".join([f"v {x!r} {y!r} {z!r}" for x, y, z in vs] +
                     [f"f {a} {b} {c}" for a, b, c in fs]) + "\n"


def obj_text():
    """OBJ files: closed cubes (sometimes spoilt), or random vertices and faces."""
    return st.one_of(cube_obj(), random_obj())


@st.composite
def random_obj(draw):
    """OBJ files: a few vertices (finite or not) and faces (indices in or out of range,
    degenerate, negative), now and then garbage lines."""
    nv = draw(st.integers(0, 10))
    coord = st.one_of(st.floats(-2, 2), st.floats(-2, 2), st.sampled_from(
        [float("nan"), float("inf"), 1e300, 0.0]))
    lines = [f"v {draw(coord)} {draw(coord)} {draw(coord)}" for _ in range(nv)]
    index = st.integers(-nv - 2, nv + 2)
    for _ in range(draw(st.integers(0, 14))):
        lines.append(f"f {draw(index)} {draw(index)} {draw(index)}")
    if draw(st.booleans()):
        lines.insert(draw(st.integers(0, len(lines))), draw(st.text(max_size=20)))
    return "\n".join(lines) + "\n"


ASSET_MUTATIONS = ("drop", "dtype", "shape", "nan", "negate", "string", "extra", "swap",
                   "object", "scale", "zero_d", "version")


@st.composite
def asset_arrays(draw, base):
    """The arrays of a valid asset (`base`: name -> ndarray) with one to three mutations."""
    arrays = dict(base)
    for _ in range(draw(st.integers(0, 3))):
        how = draw(st.sampled_from(ASSET_MUTATIONS))
        key = draw(st.sampled_from(sorted(arrays) or ["centres_body_m"]))
        arrays = _mutate(arrays, key, how, draw)
    return arrays


def _mutate(arrays, key, how, draw):
    a = arrays.get(key, np.zeros(3))
    out = dict(arrays)
    if how == "drop":
        out.pop(key, None)
    elif how == "dtype":
        dtype = draw(st.sampled_from([np.float16, np.float32, np.float64, np.int64, np.int8,
                                      np.uint32, np.bool_, np.complex128]))
        out[key] = np.asarray(a).astype(dtype) if np.asarray(a).dtype.kind != "U" else \
            np.zeros(np.shape(a), dtype)
    elif how == "shape":
        out[key] = np.zeros(draw(st.sampled_from([(0, 3), (5,), (2, 2), (1, 3, 3), (3,), ()])))
    elif how == "nan" and np.asarray(a).dtype.kind == "f" and np.size(a):
        b = np.array(a, copy=True)
        b.flat[draw(st.integers(0, b.size - 1))] = draw(st.sampled_from(
            [np.nan, np.inf, -np.inf, 1e38]))
        out[key] = b
    elif how == "negate" and np.asarray(a).dtype.kind in "fi":
        out[key] = -np.asarray(a)
    elif how == "string":
        out[key] = np.array(draw(st.text(max_size=8)))
    elif how == "extra":
        out[draw(st.sampled_from(["pickle", "x", "centres_body_m2"]))] = np.zeros(2)
    elif how == "swap":
        other = draw(st.sampled_from(sorted(arrays) or [key]))
        out[key], out[other] = arrays.get(other, a), a
    elif how == "object":
        out[key] = np.array(["a", 1], dtype="U")
    elif how == "scale" and np.asarray(a).dtype.kind == "f":
        out[key] = np.asarray(a) * draw(st.sampled_from([0.0, 1e-30, 1.0001, 1e30]))
    elif how == "zero_d":
        out[key] = np.asarray(np.ravel(a)[:1].reshape(()) if np.size(a) else 0.0)
    elif how == "version":
        out["format_version"] = np.array(draw(st.sampled_from([0, 2, -1, 2 ** 40, 1.0,
                                                               np.nan])))
    return out
