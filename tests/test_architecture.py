"""The import layers hold (import-linter contracts in pyproject.toml): model < components <
configuration < closed loop < codegen < analysis/ident < diagnostics < engines < studies < cli,
and no import cycle between the modules of any subpackage."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_kept():
    """`lint-imports` reports every contract kept (exit 0)."""
    exe = Path(sys.executable).parent / "lint-imports"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "importlinter.cli"]
    proc = subprocess.run(cmd + ["--no-cache"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout
