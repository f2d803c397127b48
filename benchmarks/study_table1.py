"""Table 1 of the paper (Sec. 4.2): where does "adaptive makes 7 calibrations where Shi makes 1" hold?

Usage::

    python benchmarks/study_table1.py [--seeds 50] [--jobs 0] [--out benchmarks/output/table1_study]

The real experiment: 35 stations, "each time, the gripper is moved closer to
the mark than the previous one", "the translation become larger and larger";
adaptive made 7 calibrations, Shi's method 1. Here a family of such approach
paths (``calib.synthetic.approach_stream``: pose level, a stereo IR tracker's
noise) is swept over what the text leaves open:

* the path: how far it approaches (distance span, to 0.55 m) and whether it
  stays in front of the marker (``lateral``: the camera within that distance
  of the marker's normal) or wanders over the 45-degree viewing cap;
* the gripper's move per station: growing 4 -> 12 cm (the text), constant 4 cm,
  or free (set by the rotation and the approach);
* the rotation per station: 5-15 or 10-40 degrees;
* the tracker's noise: 0.02 deg / 0.2 mm at 1 m, and 0.1 deg / 1 mm (a 2008
  CCIR rig), on the camera poses; the robot's 0.005 deg / 0.05 mm.

Each cell runs ``--seeds`` paths through ``shi``, ``adaptive`` and
``adaptive+`` (``rms="paper"``: the A X - X B residual of Sec. 4.2) and, to
test a reading of the Main Algorithm, the two paper policies with the base
station of the motion sought moving on after every failed candidate
("sliding": each candidate a single step) instead of staying fixed while j
grows (steps 6 and 12, as written and as ``calib.selection`` implements
them), and, to find what caps the adaptive policy, adaptive without step
15's tightening after a calibration ("steady"), with either base. The
claim holds on a path when Shi makes at most 1 calibration and adaptive at
least 4. Written: ``OUT.md`` (tables), ``OUT.json`` (every cell),
``OUT.png`` (the figure).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from irhandeye.calib.errors import HandeyeError  # noqa: E402
from irhandeye.calib.online import OnlineCalibrator  # noqa: E402
from irhandeye.calib.selection import PaperSelector  # noqa: E402
from irhandeye.calib.thresholds import ThresholdConfig  # noqa: E402
from irhandeye.calib.synthetic import approach_stream  # noqa: E402
from irhandeye.executor import map_tasks  # noqa: E402

SPANS = (0.6, 0.2, 0.05)                         # far - near, metres (near = 0.55 m)
LATERALS = (None, 0.12, 0.06)                    # metres from the marker's normal, None = the whole cap
STEPS = {"growing 4-12 cm": (0.04, 0.12), "constant 4 cm": (0.04, 0.04), "free": None}
ROTATIONS = ((5.0, 15.0), (10.0, 40.0))
NOISES = {"0.02 deg, 0.2 mm": (0.02, 0.2), "0.1 deg, 1 mm": (0.1, 1.0)}
POLICIES = ("shi", "adaptive", "adaptive+", "shi-sliding", "adaptive-sliding", "adaptive-steady",
            "adaptive-sliding-steady")
#: The ablation: the paper's adaptive policy without step 15's tightening after a calibration ("steady").
STEADY = ThresholdConfig(tighten=1.0, shrink_d=1.0)


class SlidingSelector(PaperSelector):
    """The paper's selection read with a sliding base: after a failed candidate the next one starts at its end."""

    def _seek_first(self, i, label, Q, P):
        out = super()._seek_first(i, label, Q, P)
        if self._phase == "first":
            self._base = (label, Q, P)
        return out

    def _seek_second(self, j, label, Q, P):
        out = super()._seek_second(j, label, Q, P)
        if out is None:
            self._base = (label, Q, P)
        return out


def _dominant_rule(sel) -> str:
    s = sel.search
    fails = {"Rule 1": s.get("fail_alpha", 0), "Rule 2": s.get("fail_beta", 0), "Rule 3": s.get("fail_d", 0)}
    return max(fails, key=fails.get) if any(fails.values()) else "-"


def run_cell(task: dict) -> dict:
    """Every policy on ``seeds`` approach paths of one setting; counts per path and the rule that failed most."""
    counts = {p: [] for p in POLICIES}
    rules = {"shi": [], "adaptive": []}
    placed = 0
    for seed in range(task["seeds"]):
        try:
            s = approach_stream(np.random.default_rng([seed, 35]), 35, distance=(0.55 + task["span"], 0.55),
                                gripper_step=task["step"], step_angle_deg=task["rotation"],
                                lateral=task["lateral"], cam_noise=task["noise"], max_tries=2000)
        except HandeyeError:
            continue                             # this setting cannot place the path: left out, counted
        placed += 1
        for p in POLICIES:
            base = p.replace("-sliding", "").replace("-steady", "")
            cal = OnlineCalibrator(base, rms="paper", fuse=False)
            config = STEADY if p.endswith("-steady") else None
            if "-sliding" in p:
                cal._selector = SlidingSelector(adaptive=base == "adaptive", config=config)
            elif config is not None:
                cal._selector = PaperSelector(adaptive=True, config=config)
            for k in range(len(s.t)):
                cal.add(s.t[k], s.cam2marker[k], s.gripper2base[k])
            counts[p].append(len(cal.calibrations))
            if p in rules:
                rules[p].append(_dominant_rule(cal._selector))
    out = {k: v for k, v in task.items() if k != "seeds"}
    out["paths"] = placed
    out["mean"] = {p: float(np.mean(v)) if v else None for p, v in counts.items()}
    out["max"] = {p: int(max(v)) if v else None for p, v in counts.items()}
    sh, ad = np.array(counts["shi"]), np.array(counts["adaptive"])
    sl_sh, sl_ad = np.array(counts["shi-sliding"]), np.array(counts["adaptive-sliding"])
    out["claim"] = float(np.mean((sh <= 1) & (ad >= 4))) if placed else None
    out["claim_sliding"] = float(np.mean((sl_sh <= 1) & (sl_ad >= 4))) if placed else None
    out["adaptive_beats_shi"] = float(np.mean(ad > sh)) if placed else None
    out["claim_weak"] = float(np.mean((sh <= 1) & (ad >= 2))) if placed else None
    for p in ("adaptive-steady", "adaptive-sliding-steady"):
        a = np.array(counts[p])
        out[f"claim_{p}"] = float(np.mean((sh <= 1) & (a >= 4))) if placed else None
    # the same reading of the base for both: Shi sliding too
    sl_st = np.array(counts["adaptive-sliding-steady"])
    out["claim_both_sliding_steady"] = float(np.mean((sl_sh <= 1) & (sl_st >= 4))) if placed else None
    for p, r in rules.items():
        vals, n = np.unique(r, return_counts=True) if r else ([], [])
        out[f"stops_{p}"] = {str(v): int(c) for v, c in zip(vals, n)}
    return out


def _fmt(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


def write_outputs(cells: list[dict], out: Path, seeds: int, seconds: float) -> None:
    lines = [f"# Table 1 study (`python benchmarks/study_table1.py --seeds {seeds}`, {seconds:.0f} s)", "",
             "Mean calibrations per 35-station approach path (shi / adaptive / adaptive+; then the two paper",
             "policies under the sliding-base reading), the fraction of paths where the claim holds (Shi <= 1,",
             "adaptive >= 4) as written / sliding, the fraction where adaptive makes more than Shi and where",
             "Shi makes at most 1 and adaptive at least 2 (the claim, weakened), and the rule the faithful",
             "adaptive search was failing at the end (R1 axes, R2 rotation, R3 translation; paths counted);",
             "then the ablation: adaptive without step 15's tightening after a calibration, with the base as",
             "written and sliding, and the claim's fraction for each (against Shi as written; last, against",
             "Shi with the sliding base too).", ""]
    for noise in NOISES:
        for rot in ROTATIONS:
            lines += [f"## rotation {rot[0]:g}-{rot[1]:g} deg per station, tracker noise {noise}", "",
                      "| span | lateral | move | paths | shi | adaptive | adaptive+ | shi sliding | adaptive sliding "
                      "| claim | claim sliding | adaptive > shi | shi <= 1, adaptive >= 2 | adaptive stops at "
                      "| no step 15 | no step 15, sliding | claim, no step 15 | claim, no step 15, sliding "
                      "| the same against Shi sliding |",
                      "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
            for c in cells:
                if c["noise_name"] != noise or tuple(c["rotation"]) != rot:
                    continue
                m = c["mean"]
                stops = ", ".join(f"{k.replace('Rule ', 'R')} {v}" for k, v in sorted(c["stops_adaptive"].items()))
                lat = "cap" if c["lateral"] is None else f"{100 * c['lateral']:g} cm"
                lines.append(f"| {c['span']:g} m | {lat} | {c['step_name']} | {c['paths']} | {_fmt(m['shi'])} | "
                             f"{_fmt(m['adaptive'])} | {_fmt(m['adaptive+'])} | {_fmt(m['shi-sliding'])} | "
                             f"{_fmt(m['adaptive-sliding'])} | {_fmt(c['claim'])} | {_fmt(c['claim_sliding'])} | "
                             f"{_fmt(c['adaptive_beats_shi'])} | {_fmt(c['claim_weak'])} | {stops} | "
                             f"{_fmt(m['adaptive-steady'])} | {_fmt(m['adaptive-sliding-steady'])} | "
                             f"{_fmt(c['claim_adaptive-steady'])} | {_fmt(c['claim_adaptive-sliding-steady'])} | "
                             f"{_fmt(c['claim_both_sliding_steady'])} |")
            lines.append("")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    out.with_suffix(".json").write_text(json.dumps({"seeds": seeds, "seconds": round(seconds, 1), "cells": cells},
                                                   indent=1) + "\n", encoding="utf-8")
    try:
        import matplotlib
    except ImportError:
        print("matplotlib not installed: no figure", file=sys.stderr)
        return
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    noise = next(iter(NOISES))
    rows = [(sp, la) for sp in SPANS for la in LATERALS]
    cols = [(st, rot) for rot in ROTATIONS for st in STEPS]
    panels = [("shi", "Shi (as written)"), ("adaptive", "adaptive (as written)"), ("adaptive+", "adaptive+ (ours)"),
              ("adaptive-sliding", "adaptive, sliding-base reading"),
              ("adaptive-sliding-steady", "adaptive, sliding base, no step 15")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 5.2), sharey=True)
    index = {(c["span"], c["lateral"], c["step_name"], tuple(c["rotation"])): c for c in cells
             if c["noise_name"] == noise}
    for ax, (pol, title) in zip(axes, panels):
        grid = np.full((len(rows), len(cols)), np.nan)
        for i, (sp, la) in enumerate(rows):
            for j, (st, rot) in enumerate(cols):
                c = index.get((sp, la, st, rot))
                if c and c["mean"][pol] is not None:
                    grid[i, j] = c["mean"][pol]
        im = ax.imshow(grid, vmin=0, vmax=8, cmap="viridis", aspect="auto")
        for i in range(len(rows)):
            for j in range(len(cols)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.1f}", ha="center", va="center", fontsize=7,
                            color="w" if grid[i, j] < 4 else "k")
        ax.set_title(title, fontsize=10)
        ax.set_xticks(range(len(cols)))
        ax.set_xticklabels([f"{st}\n{rot[0]:g}-{rot[1]:g} deg" for st, rot in cols], rotation=60, fontsize=7)
        ax.set_yticks(range(len(rows)))
        ax.set_yticklabels([f"span {sp:g} m, " + ("cap" if la is None else f"lateral {100 * la:g} cm")
                            for sp, la in rows], fontsize=7)
    fig.colorbar(im, ax=axes, shrink=0.8, label="mean calibrations per 35-station path (paper: adaptive 7, Shi 1)")
    fig.suptitle(f"Table 1 study: approach paths, tracker noise {noise}, {seeds} paths per cell", fontsize=11)
    fig.savefig(out.with_suffix(".png"), dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50, help="paths per cell (default 50)")
    ap.add_argument("--jobs", type=int, default=0, help="local worker processes (default: every CPU)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "output" / "table1_study"),
                    help="output path without suffix (default benchmarks/output/table1_study)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tasks = [{"span": sp, "lateral": la, "step_name": sn, "step": STEPS[sn], "rotation": rot, "noise_name": nn,
              "noise": NOISES[nn], "seeds": args.seeds}
             for nn, rot, sp, la, sn in itertools.product(NOISES, ROTATIONS, SPANS, LATERALS, STEPS)]
    t0 = time.perf_counter()
    cells = map_tasks(run_cell, tasks, jobs=args.jobs,
                      on_result=lambda d, n: print(f"study: {d}/{n} cells", file=sys.stderr) if d % 12 == 0 else None)
    seconds = time.perf_counter() - t0
    write_outputs(cells, out, args.seeds, seconds)
    best = max(cells, key=lambda c: (c["mean"]["adaptive"] or 0) - (c["mean"]["shi"] or 0))
    print(f"{len(cells)} cells x {args.seeds} paths in {seconds:.0f} s; wrote {out}.md/.json/.png")
    print(f"claim (Shi <= 1, adaptive >= 4) as written: on {sum((c['claim'] or 0) > 0 for c in cells)} cells, "
          f"at most {max(c['claim'] or 0 for c in cells):.2f} of their paths; under the sliding reading: "
          f"{sum((c['claim_sliding'] or 0) > 0 for c in cells)} cells, at most "
          f"{max(c['claim_sliding'] or 0 for c in cells):.2f}")
    for p in ("adaptive-steady", "adaptive-sliding-steady"):
        key = f"claim_{p}"
        print(f"claim with {p} (no step 15 tightening): on {sum((c[key] or 0) > 0 for c in cells)} cells, at most "
              f"{max(c[key] or 0 for c in cells):.2f} of their paths; mean calibrations "
              f"{np.mean([c['mean'][p] for c in cells]):.2f}, most on one path {max(c['max'][p] for c in cells)}")
    print(f"claim with adaptive-sliding-steady against shi-sliding: on "
          f"{sum((c['claim_both_sliding_steady'] or 0) > 0 for c in cells)} cells, at most "
          f"{max(c['claim_both_sliding_steady'] or 0 for c in cells):.2f} of their paths")
    print(f"adaptive ahead of Shi the most: {best['mean']['adaptive']:.2f} per path (shi {best['mean']['shi']:.2f}; "
          f"ahead on {best['adaptive_beats_shi']:.2f} of the paths) at span "
          f"{best['span']} m, lateral {best['lateral']}, move {best['step_name']}, rotation {best['rotation']}, "
          f"noise {best['noise_name']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
