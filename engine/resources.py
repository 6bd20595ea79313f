"""Data files shipped inside the package (the `hetflow.assets` folder), read through
`importlib.resources`, so they are found the same way from a wheel, an editable install or
a source checkout. A missing file is an AssetError, never a silent stand-in."""
from importlib import resources
from pathlib import Path

from .errors import AssetError

PACKAGE = "hetflow.assets"


def packaged(name) -> Path:
    """The path of the packaged data file `name` (e.g. "teapot_76.npz")."""
    try:
        entry = resources.files(PACKAGE) / name
    except ModuleNotFoundError as exc:  # pragma: no cover - a broken install
        raise AssetError(f"the package data folder {PACKAGE} is not installed; reinstall "
                         "hetflow") from exc
    if not entry.is_file():
        raise AssetError(f"packaged data file {name!r} is missing from {PACKAGE} "
                         f"({entry}); reinstall hetflow or rebuild the wheel with its assets")
    return Path(str(entry))  # the assets ship as plain files (not zipped)


def packaged_names() -> list:
    """Names of the data files shipped in hetflow.assets."""
    return sorted(e.name for e in resources.files(PACKAGE).iterdir()
                  if e.is_file() and not e.name.endswith((".py", ".pyc")))
