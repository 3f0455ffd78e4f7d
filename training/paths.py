"""Where the shipped files live: the trainer's own models and the package's policies. Training
never writes into either (runs write into their run directories; ``training.ship`` copies a
finished policy deliberately)."""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
"""The trainer's shipped models (reward models, the frozen view encoder)."""
PACKAGE_WEIGHTS = Path(__file__).resolve().parent.parent / "hybridmp" / "weights"
"""The package's shipped policies and their model cards."""
