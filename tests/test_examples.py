"""The examples run as a user would run them, each in a fresh folder, and say what they did."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(name: str, folder: Path) -> str:
    completed = subprocess.run([sys.executable, str(EXAMPLES / name)], cwd=folder,
                               capture_output=True, text=True, timeout=600)
    assert completed.returncode == 0, completed.stderr[-3000:]
    return completed.stdout


def test_user_system_example(tmp_path):
    out = _run("user_system.py", tmp_path)
    assert "policy error on the optimal pairs" in out and (tmp_path / "cart.npz").is_file()


@pytest.mark.slow
def test_user_environment_example(tmp_path):
    out = _run("user_environment.py", tmp_path)
    assert (tmp_path / "balance.npz").is_file()
    mean = float(out.split("IOCfDMQ: return ")[1].split()[0])
    assert mean > 90, out  # held up for (nearly) all 100 steps; reached 99.9
