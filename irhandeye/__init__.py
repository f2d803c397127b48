"""The ``handeye`` command line: wires ``vision``, ``robot`` and ``calib`` together."""

__version__ = "0.1.0"
