"""Shared by the robot source tests."""

import threading
import time

import pytest


@pytest.fixture
def read_while_away():
    """``read_while_away(src)``: one read, then five reads each after 0.5 s away, in a thread given
    30 s; returns the samples, and fails naming how many reads were done if one did not return."""

    def run(src, reads: int = 5, away: float = 0.5, limit: float = 30.0) -> list:
        got: list = []

        def reader():
            got.append(src.read())
            for _ in range(reads):
                time.sleep(away)
                got.append(src.read())

        th = threading.Thread(target=reader, daemon=True)
        th.start()
        th.join(limit)
        assert not th.is_alive(), f"read() did not return ({len(got)} of {reads + 1} reads done)"
        return got

    return run
