#!/usr/bin/env bash
# Run the recording tests against one rerun-sdk version (the floor in pyproject.toml's
# "record" extra, by default), to prove that floor:   bash tools/rerun_floor.sh [VERSION]
# A throw-away venv gets rerun-sdk==VERSION alone; its other dependencies (pyarrow, numpy,
# hetflow's own) come from .venv through a .pth line, hetflow from this source tree.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
py=$root/.venv/bin/python
version=${1:-$(sed -n 's/^record = \["rerun-sdk>=\([0-9.]*\)".*/\1/p' "$root/pyproject.toml")}
work=$(mktemp -d /tmp/hetflow-rerun-floor.XXXXXX)
trap 'rm -rf "$work"' EXIT
"$py" -m venv --without-pip "$work/venv"
site=$("$work/venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
"$py" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])" > "$site/_outer_deps.pth"
"$py" -m pip --python "$work/venv/bin/python" install -q --no-deps "rerun-sdk==$version"
mkdir -p "$work/pp"; ln -s "$root/engine" "$work/pp/hetflow"
cd "$root"
echo "rerun-sdk $("$work/venv/bin/python" -c 'import rerun; print(rerun.__version__)') from $("$work/venv/bin/python" -c 'import rerun; print(rerun.__file__)')"
PYTHONPATH="$work/pp" "$work/venv/bin/python" -m pytest -q -p no:cacheprovider \
  tests/test_recording*.py tests/test_voxelize.py::test_cli_shell_record_and_progress "${@:2}"
