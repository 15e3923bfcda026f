"""Style is checked by the test suite (the ament_python template's flake8 test, with ruff)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_ruff_clean():
    proc = subprocess.run([sys.executable, '-m', 'ruff', 'check', 'dnc_mpc_ros', 'vehicle_sim',
                           'test', 'setup.py'], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
