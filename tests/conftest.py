"""Shared by every test folder: ``tests/`` on ``sys.path`` for the harness modules (``rtde_harness``)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def pytest_collection_modifyitems(config, items):
    """Tests that run against the clock (the ``realtime-*`` xdist groups) are also marked ``realtime``,
    so that they can run apart from the computing ones (README: the test command)."""
    for item in items:
        group = item.get_closest_marker("xdist_group")
        if group is not None and group.args and str(group.args[0]).startswith("realtime"):
            item.add_marker("realtime")
