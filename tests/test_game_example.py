"""examples/game_loop.py runs headless: a teapot dropped after a second, the paddle steered,
events printed, the budgeted tick's accounting printed at the end."""
import importlib.util
from pathlib import Path

import pytest


@pytest.mark.slow
def test_example_host_loop_runs(capsys):
    path = Path(__file__).parents[1] / "examples" / "game_loop.py"
    spec = importlib.util.spec_from_file_location("game_loop_example", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--seconds", "1.1"]) == 0
    out = capsys.readouterr().out
    assert "1 teapots dropped, 5 bodies" in out
    assert "contact_began" in out or "entered_fluid" in out
