"""``handeye report RESULT.json --out report.png``: thresholds, RMS and fused X against station index."""

from __future__ import annotations

from calib.errors import HandeyeError

import argparse
import sys

HELP = "plot a result: thresholds, RMS per calibration and the fused estimate (needs matplotlib)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", metavar="RESULT.json", help="result of replay, solve or calibrate")
    parser.add_argument("--out", required=True, metavar="REPORT.png", help="image to write (.png, .pdf, .svg)")
    parser.add_argument("--title", default=None, help="figure title (default: the result file name)")


def run(args) -> int:
    from handeye.result_json import read_result

    res = read_result(args.result)
    try:
        from handeye.plot import plot_result, import_pyplot

        import_pyplot()
    except ModuleNotFoundError:
        print("handeye report: error: matplotlib is not installed "
              "(pip install 'handeye[plot]' or pip install matplotlib)", file=sys.stderr)
        return 2
    plot_result(res, args.out, title=args.title or str(args.result))
    print(f"report        {args.out}")
    return 0
