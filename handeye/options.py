"""Options that several commands share, defined once (standard library only: ``handeye --help`` stays fast)."""

from __future__ import annotations

__all__ = ["add_solve_arguments"]


def add_solve_arguments(parser) -> None:
    """The options of the calibration stage, the same on ``solve``, ``replay`` and ``calibrate``."""
    parser.add_argument("--policy", default="adaptive", metavar="NAME",
                        help="motion selection policy: shi, adaptive (the paper's, default) or "
                             "adaptive+ (improved); the fused X uses every station whatever the policy")
    parser.add_argument("--rms", default="residual", metavar="NAME",
                        help="RMS signal driving the adaptive thresholds: residual (default), paper, "
                             "or truth (needs the true X: a session's truth.yaml, or --truth)")
    parser.add_argument("--no-fuse", action="store_true",
                        help="the paper's per-calibration path: cam2gripper is the last selected "
                             "calibration (compared with the fused X in the summary)")
