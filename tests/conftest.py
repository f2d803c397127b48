"""Shared by every test folder: ``tests/`` on ``sys.path`` for the harness modules (``rtde_harness``)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
