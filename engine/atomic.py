"""Atomic file output: every file hetflow writes goes through `atomic_write`.

The content is written to a temporary file in the target's directory, flushed and fsynced,
then renamed over the target, so a reader sees the old file or the new one, never half of
one. Only a regular file (or nothing) is replaced: a device node (/dev/full), a directory, a
FIFO or a socket at the path is refused, since a rename would put a file where it was. A
symlink is followed (its target is what gets replaced). The temporary file is removed when
anything fails, and every OS failure is an OutputError naming the path and what to do.
"""
import json
import os
import stat
import tempfile
from pathlib import Path

from .errors import OutputError


def output_path(path, what="output", make_dirs=False) -> Path:
    """The path to write `what` to, checked: not an existing non-regular file, and (unless
    make_dirs) in an existing directory. Symlinks are resolved. Raises OutputError."""
    if not isinstance(path, (str, os.PathLike)) or str(path) == "":
        raise OutputError(f"{what}: the output path must be a file name, got {path!r}")
    target = Path(os.path.realpath(path))
    try:
        st = os.stat(target)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputError(f"{what}: cannot inspect {path} ({exc.strerror}); choose another "
                          "path") from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file (a device, " \
            "FIFO or socket)"
        raise OutputError(f"{what}: {path} is {kind}; hetflow replaces only regular files, "
                          "so give the name of a file to write")
    parent = target.parent
    if make_dirs:
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{what}: cannot create the directory {parent} "
                              f"({exc.strerror or exc}); choose another path") from None
    elif not parent.is_dir():
        raise OutputError(f"{what}: the directory {parent} does not exist; create it or "
                          "choose another path")
    return target


def _mode_for(target):
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def atomic_write(path, write, *, binary=True, what="output", make_dirs=False) -> Path:
    """Call write(fileobj) on a temporary file next to `path`, then rename it over `path`.
    Returns the path written (symlinks resolved). Any failure removes the temporary file;
    OS failures become OutputError, other exceptions from `write` pass through unchanged."""
    target = output_path(path, what, make_dirs)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise OutputError(f"{what}: cannot write in {target.parent} ({exc.strerror or exc}); "
                          "check its permissions or choose another path") from None
    try:
        with os.fdopen(fd, "wb" if binary else "w", encoding=None if binary else "utf-8") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _mode_for(target))
        os.replace(tmp, target)
    except OSError as exc:
        _remove(tmp)
        raise OutputError(f"{what}: writing {path} failed ({exc.strerror or exc}); nothing "
                          "was replaced") from exc
    except BaseException:
        _remove(tmp)
        raise
    return target


def atomic_write_text(path, text, **kw) -> Path:
    return atomic_write(path, lambda fh: fh.write(text), binary=False, **kw)


def atomic_write_json(path, obj, **kw) -> Path:
    """`obj` as JSON (NaN written as JSON's non-standard NaN, as json.dump does)."""
    return atomic_write(path, lambda fh: json.dump(obj, fh), binary=False, **kw)


def _remove(tmp):
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass
