"""Test set-up: a headless matplotlib backend and the repository's paths."""

import os
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
DIAGRAMS = ROOT / "diagrams"
