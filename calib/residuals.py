"""The RMS signal of a calibration, which drives Algorithms I-III (``rms=`` of the calibrator).

Three signals, each a pair ``(rms_rotation, rms_translation)``:

``"truth"``
    Error against the true X (simulation only): RMS of the entries of
    ``R_est - R_true`` and RMS of the entries of ``t_est - t_true`` (metres).
    The paper's Fig. 3 plots the relative ``||t_est - t|| / ||t||``; the factor
    ``1 / ||t||`` is a constant that the normalisation of Sec. 3.2 (division by
    the maximum of five values) removes, so metres are kept.
``"paper"``
    Sec. 4.2: ``A X - X B = [[dR, dT], [0, 0]]`` over the motions the
    calibration used; RMS of the entries of dR and of dT (metres).
``"residual"``
    The same residual over recent motions that the calibration did *not* use
    (held out): pairs of recent stations, excluding the calibration's own
    motions. A calibration that only fits its own two motions (which
    Andreff's solution does nearly exactly, whatever the noise) is not judged
    on them; held-out motions show its real error. The default for real data.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RMS_SIGNALS", "rms_truth", "rms_ax_xb", "heldout_rms"]

RMS_SIGNALS = ("truth", "paper", "residual")


def rms_truth(cam2gripper, cam2gripper_true) -> tuple[float, float]:
    """RMS of the rotation-matrix entries' error and of the translation error (metres) against the true X."""
    X = np.asarray(cam2gripper, dtype=float)
    T = np.asarray(cam2gripper_true, dtype=float)
    dR = X[:3, :3] - T[:3, :3]
    dt = X[:3, 3] - T[:3, 3]
    return float(np.sqrt(np.mean(dR * dR))), float(np.sqrt(np.mean(dt * dt)))


def rms_ax_xb(cam2gripper, gripper_motions, cam_motions) -> tuple[float, float]:
    """RMS of the entries of dR and dT in ``A_k X - X B_k`` over the motions (Sec. 4.2).

    Parameters
    ----------
    cam2gripper : (4, 4)
    gripper_motions, cam_motions : (m, 4, 4), m >= 1

    Returns
    -------
    (rms_rotation, rms_translation) : float (no unit), float (metres); NaN if m = 0.
    """
    A = np.asarray(gripper_motions, dtype=float).reshape(-1, 4, 4)
    B = np.asarray(cam_motions, dtype=float).reshape(-1, 4, 4)
    if A.shape[0] == 0:
        return float("nan"), float("nan")
    X = np.asarray(cam2gripper, dtype=float)
    D = A @ X - X @ B
    dR = D[:, :3, :3]
    dT = D[:, :3, 3]
    return float(np.sqrt(np.mean(dR * dR))), float(np.sqrt(np.mean(dT * dT)))


def _heldout_pairs(labels, used) -> list[tuple[int, int]]:
    """Index pairs (a, b), a < b, of the window whose station labels form no motion in ``used``."""
    used_set = {(min(a, b), max(a, b)) for a, b in used}
    w = len(labels)
    return [(a, b) for a in range(w) for b in range(a + 1, w)
            if (min(labels[a], labels[b]), max(labels[a], labels[b])) not in used_set]


def heldout_rms(cam2gripper, labels, gripper2base, cam2marker, used) -> tuple[float, float]:
    """``rms_ax_xb`` over the held-out motions, computed from the stations without forming the motions.

    The held-out motions are those between all pairs ``a < b`` of the given recent
    stations (``labels`` (w,) int, in stream order; ``gripper2base``, ``cam2marker``
    (w, 4, 4)) except the ``used`` ones ((start, end) labels of the motions the
    calibration used, either order).

    With S_i = R_Qi R_X R_Pi^T and m_i = R_Qi t_X + t_Qi (the marker rotation and
    the camera origin in the base frame as station i sees them), the residual of
    the motion a -> b is, up to a rotation by R_Qa (which keeps norms),
    ``dR = S_b - S_a`` and ``dT = m_b - m_a - S_a (t_Pb - t_Pa)``.

    Returns
    -------
    (rms_rotation, rms_translation), NaN when no motion is held out.
    """
    labels = [int(v) for v in labels]
    X = np.asarray(cam2gripper, dtype=float)
    Q = np.asarray(gripper2base, dtype=float)
    P = np.asarray(cam2marker, dtype=float)
    pairs = _heldout_pairs(labels, used)
    if not pairs:
        return float("nan"), float("nan")
    ia, ib = np.array(pairs).T
    S = Q[:, :3, :3] @ X[:3, :3] @ np.swapaxes(P[:, :3, :3], 1, 2)     # (w, 3, 3)
    m = Q[:, :3, :3] @ X[:3, 3] + Q[:, :3, 3]                           # (w, 3)
    dR = S[ib] - S[ia]
    dT = m[ib] - m[ia] - np.einsum("pij,pj->pi", S[ia], P[ib, :3, 3] - P[ia, :3, 3])
    return float(np.sqrt(np.mean(dR * dR))), float(np.sqrt(np.mean(dT * dT)))
