"""Plots of a calibration result (needs the ``plot`` extra: matplotlib).

:func:`plot_result` draws, against the station index, what the paper's Fig. 3
shows for one run -- the RMS of each calibration -- together with the
selection thresholds that produced them and the fused estimate with its
uncertainty band. Everything comes from the result JSON: ``history`` (the
calibrator's entries: ``station_k`` (or ``station_j``), ``sin_alpha0``,
``beta0``, ``d0``, ``rms_rotation``, ``rms_translation``) and
``fused_history`` (written by ``handeye replay`` / ``calibrate``).
"""

from __future__ import annotations

import math
import warnings

__all__ = ["plot_result", "import_pyplot", "figure_format", "save_figure", "fused_points", "calibration_points", "threshold_points", "error_points"]


def import_pyplot():
    """Import ``matplotlib.pyplot`` with the non-interactive Agg backend.

    Raises
    ------
    ModuleNotFoundError
        matplotlib is not installed.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def figure_format(path, what: str = "--out") -> str:
    """The image format of ``path`` from its suffix (``png`` without one); the path is checked for writing.

    Raises
    ------
    HandeyeError
        A suffix matplotlib cannot write (the message lists those it can), or a path
        :func:`formats.files.check_output_path` refuses.
    """
    from pathlib import Path

    from irhandeye.calib.errors import HandeyeError
    from irhandeye.formats.files import check_output_path

    p = check_output_path(path, what)
    suffix = Path(p).suffix.lower().lstrip(".")
    if not suffix:
        return "png"
    import_pyplot()
    from matplotlib.figure import Figure

    supported = Figure().canvas.get_supported_filetypes()
    if suffix not in supported:
        raise HandeyeError(f"{what} {p}: cannot write a .{suffix} image; expected one of "
                           f"{', '.join('.' + k for k in sorted(supported))} (or no suffix: PNG)")
    return suffix


def save_figure(fig, path, what: str = "--out", **kwargs) -> None:
    """Write ``fig`` to exactly ``path`` (the format from its suffix, PNG without one), atomically.

    Goes through :func:`formats.files.atomic_write` like every writer of the tool: a
    temporary file in the destination, renamed over ``path`` once complete.
    """
    from irhandeye.formats.files import atomic_write

    fmt = figure_format(path, what)
    with atomic_write(path, what, mode="wb") as f:
        fig.savefig(f, format=fmt, **kwargs)


#: Largest magnitude of a number drawn from a result file: beyond, a value is damaged (and
#: matplotlib cannot place ticks on an axis that spans 1e308).
_MAX_PLOTTED = 1e12


def _plain_number(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            and abs(v) <= _MAX_PLOTTED)


def _station(entry: dict):
    for key in ("station_k", "station_j", "station", "station_i"):
        v = entry.get(key)
        if _plain_number(v):
            return v
    return None


def _num(entry: dict, key: str):
    v = entry.get(key)
    return float(v) if _plain_number(v) else None


def _vector3(v):
    """A list of 3 plottable numbers as floats, else None."""
    if isinstance(v, list) and len(v) == 3 and all(_plain_number(x) for x in v):
        return [float(x) for x in v]
    return None


def fused_points(fused_history) -> list:
    """The entries of ``fused_history`` that can be drawn: a station, ``translation_m`` and ``rotation_vector``
    (3 numbers each), the std values as numbers or NaN. Damaged entries are left out."""
    out = []
    for e in fused_history or ():
        if not isinstance(e, dict):
            continue
        s, t, r = _num(e, "station"), _vector3(e.get("translation_m")), _vector3(e.get("rotation_vector"))
        if s is None or t is None or r is None or math.hypot(*r) > 100.0:
            continue
        entry = {"station": s, "translation_m": t, "rotation_vector": r}
        for k in ("std_translation_mm", "std_rotation_deg", "error_rotation_deg", "error_translation_mm"):
            v = _num(e, k)
            entry[k] = float("nan") if v is None else v
        entry["has_error"] = _num(e, "error_rotation_deg") is not None and _num(e, "error_translation_mm") is not None
        out.append(entry)
    return out


def _log_scale_if_positive(ax, *series) -> None:
    if any(v > 0 for values in series for v in values):
        ax.set_yscale("log")


def calibration_points(history) -> dict:
    """Station index and RMS of every history entry that carries both RMS values.

    Returns
    -------
    dict with lists ``station``, ``rms_rotation``, ``rms_translation``.
    """
    return _points(history, ("rms_rotation", "rms_translation"))


def error_points(history) -> dict:
    """Station index and error against truth of every calibration entry that has one (synthetic sessions)."""
    return _points(history, ("rotation_error_deg", "translation_error_mm"))


def _points(history, keys) -> dict:
    """Station index and the numbers ``keys`` of every history entry that has all of them."""
    out = {"station": [], **{k: [] for k in keys}}
    for e in history or ():
        if not isinstance(e, dict):
            continue
        s, values = _station(e), [_num(e, k) for k in keys]
        if s is None or any(v is None for v in values):
            continue
        out["station"].append(s)
        for k, v in zip(keys, values):
            out[k].append(v)
    return out


def threshold_points(history) -> dict:
    """Station index and thresholds (sin(alpha0), beta0 in rad, d0 in m) wherever an entry gives them."""
    return _points(history, ("sin_alpha0", "beta0", "d0"))


def time_offset_points(result: dict) -> dict:
    """The cost curve of an estimated time offset: ``offset_ms``, ``cost`` (lists; empty if none),
    ``estimate_ms`` and ``std_ms`` (None if none)."""
    curve = result.get("time_offset_curve") or {}
    off, cost = curve.get("offset_s") or [], curve.get("cost") or []
    est = result.get("time_offset_estimate_s")
    std = result.get("time_offset_std_s")
    if len(off) != len(cost):
        off, cost = [], []
    return {"offset_ms": [1e3 * float(v) for v in off], "cost": [float(v) for v in cost],
            "estimate_ms": None if est is None else 1e3 * float(est),
            "std_ms": None if std is None else 1e3 * float(std)}


def _plot_time_offset(ax, curve: dict) -> None:
    """Residual cost against the time offset, with the estimate and its std."""
    ax.plot(curve["offset_ms"], curve["cost"], "o-", ms=3, label="cost at the offset (X, M re-fitted)")
    if curve["estimate_ms"] is not None:
        e, s = curve["estimate_ms"], curve["std_ms"] or 0.0
        ax.axvline(e, color="k", lw=1, label=f"estimate {e:.3f} ms")
        if s:
            ax.axvspan(e - s, e + s, color="0.85", label=f"±1 std ({s:.3f} ms)")
    ax.set_xlabel("time offset (ms): robot_t = frame_t - offset")
    ax.set_ylabel("chi-square / station")
    ax.set_title("camera-robot time offset: residual cost")
    ax.legend(loc="best", fontsize="small")


def plot_result(result: dict, out_path, *, title: str | None = None) -> None:
    """Draw thresholds, RMS per calibration and the fused estimate against station index.

    Parameters
    ----------
    result : dict
        A result JSON as ``handeye replay`` writes it.
    out_path : str or Path
        Image file, written exactly there (the format follows the suffix: .png, .pdf,
        .svg; PNG without a suffix), atomically (:func:`save_figure`).
    title : str, optional
    """
    import numpy as np

    plt = import_pyplot()
    history = result.get("history") or []
    thr = threshold_points(history)
    cal = calibration_points(history)
    fused = fused_points(result.get("fused_history"))

    err = error_points(history)
    rows = 5 if err["station"] else 4
    curve = time_offset_points(result)
    extra = 1 if curve["offset_ms"] else 0
    fig, axes = plt.subplots(rows + extra, 1, figsize=(8, (11 if rows == 4 else 13.5) + 2.7 * extra))
    for a in axes[1:rows]:  # the station-index panels share their x axis (the cost curve has its own)
        a.sharex(axes[0])
    if extra:
        _plot_time_offset(axes[rows], curve)
    ax = axes[0]
    if thr["station"]:
        ax.step(thr["station"], thr["sin_alpha0"], where="post", label=r"sin $\alpha_0$")
        ax.step(thr["station"], thr["beta0"], where="post", label=r"$\beta_0$ (rad)")
        ax2 = ax.twinx()
        ax2.step(thr["station"], thr["d0"], where="post", color="C2", label=r"$d_0$ (m)")
        ax2.set_ylabel(r"$d_0$ (m)")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="best", fontsize="small")
    else:
        ax.text(0.5, 0.5, "no thresholds in history", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("threshold")
    ax.set_title("motion selection thresholds")

    ax = axes[1]
    if cal["station"]:
        ax.plot(cal["station"], cal["rms_rotation"], "o-", label="rotation")
        ax.plot(cal["station"], cal["rms_translation"], "s--", label="translation")
        _log_scale_if_positive(ax, cal["rms_rotation"], cal["rms_translation"])
        ax.legend(loc="best", fontsize="small")
    else:
        ax.text(0.5, 0.5, "no calibration", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylabel("RMS")
    ax.set_title(f"RMS of each calibration ({len(cal['station'])} calibrations, Fig. 3)")

    if err["station"]:
        ax = axes[2]
        ax.plot(err["station"], err["rotation_error_deg"], "o-", label="rotation (deg)")
        ax.plot(err["station"], err["translation_error_mm"], "s--", label="translation (mm)")
        _log_scale_if_positive(ax, err["rotation_error_deg"], err["translation_error_mm"])
        ax.legend(loc="best", fontsize="small")
        ax.set_ylabel("error")
        ax.set_title("error of each calibration against truth.yaml")
    ax_t, ax_r = axes[rows - 2], axes[rows - 1]
    if fused:
        s = np.array([e["station"] for e in fused], dtype=float)
        t = np.array([e["translation_m"] for e in fused], dtype=float) * 1000.0
        std_t = np.array([e.get("std_translation_mm", np.nan) for e in fused], dtype=float)
        std_r = np.array([e.get("std_rotation_deg", np.nan) for e in fused], dtype=float)
        dt = t - t[-1]
        for k, name in enumerate("xyz"):
            ax_t.plot(s, dt[:, k], label=f"t{name} - final")
        ax_t.fill_between(s, -std_t, std_t, color="0.8", label="±1 std")
        from scipy.spatial.transform import Rotation

        rots = Rotation.from_rotvec(np.array([e["rotation_vector"] for e in fused], dtype=float))
        dev = np.degrees((rots * rots[-1].inv()).magnitude())
        ax_r.plot(s, dev, label="angle to final")
        ax_r.plot(s, std_r, "--", label="std")
        if all(e["has_error"] for e in fused):  # a synthetic session: against the truth
            ax_r.plot(s, [e["error_rotation_deg"] for e in fused], ":", color="k", label="error vs truth")
            ax_t.plot(s, [e["error_translation_mm"] for e in fused], ":", color="k", label="|error| vs truth")
        ax_t.legend(loc="best", fontsize="small")
        ax_r.legend(loc="best", fontsize="small")
        if len(s) > 6:  # the first few estimates are far off: scale to the rest
            k0 = len(s) // 5
            lim_t = 1.2 * max(_finite_max(np.abs(dt[k0:])), _finite_max(std_t[k0:]), 1e-3)
            ax_t.set_ylim(-lim_t, lim_t)
            ax_r.set_ylim(0, 1.2 * max(_finite_max(dev[k0:]), _finite_max(std_r[k0:]), 1e-4))
        final = fused[-1]
        ax_t.set_title(f"fused X: final t = [{', '.join(f'{v:.1f}' for v in t[-1])}] mm, "
                       f"std {final.get('std_translation_mm', float('nan')):.2f} mm")
        ax_r.set_title(f"fused X rotation: std {final.get('std_rotation_deg', float('nan')):.4f} deg")
    else:
        for a in (ax_t, ax_r):
            a.text(0.5, 0.5, "no fused estimate", ha="center", va="center", transform=a.transAxes)
    ax_t.set_ylabel("mm")
    ax_r.set_ylabel("deg")
    ax_r.set_xlabel("station index")
    for a in axes[:rows - 1]:
        a.tick_params(labelbottom=False)
    if title:
        fig.suptitle(title)
    try:
        with warnings.catch_warnings():  # matplotlib's layout notes are not the tool's lines
            warnings.simplefilter("ignore")
            fig.tight_layout()
            save_figure(fig, out_path, dpi=100)
    finally:
        plt.close(fig)


def _finite_max(a) -> float:
    import numpy as np

    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else 0.0
