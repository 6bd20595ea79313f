"""The rerun-sdk floor in pyproject.toml ("record" extra) is real: the recording tests pass
with exactly that version (tools/rerun_floor.sh installs it in a throw-away venv beside this
one; pip's cache keeps the download for the next run)."""
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def floor_version():
    text = (ROOT / "pyproject.toml").read_text()
    record = re.search(r'^record = \["rerun-sdk>=([0-9.]+)"\]', text, re.M).group(1)
    test = re.search(r'^test = \[.*"rerun-sdk>=([0-9.]+)"', text, re.M).group(1)
    assert record == test, "the test extra must allow the same floor as the record extra"
    return record


@pytest.mark.slow
def test_recording_tests_pass_at_the_rerun_floor():
    version = floor_version()
    done = subprocess.run(["bash", str(ROOT / "tools" / "rerun_floor.sh"), version, "-x"],
                          cwd=ROOT, capture_output=True, text=True, timeout=1200)
    tail = (done.stdout + done.stderr)[-3000:]
    assert done.returncode == 0, tail
    assert re.search(rf"rerun-sdk {re.escape(version)}(\.0)* from", done.stdout), done.stdout
    assert re.search(r"\d+ passed", done.stdout) and "failed" not in done.stdout
