"""``handeye report RESULT.json --out report.png``: thresholds, RMS and fused X against station index."""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import argparse

HELP = "plot a result: thresholds, RMS per calibration and the fused estimate (needs matplotlib)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", metavar="RESULT.json", help="result of replay, solve or calibrate")
    parser.add_argument("--out", required=True, metavar="REPORT.png",
                        help="image to write, exactly there (.png, .pdf, .svg; PNG without a suffix)")
    parser.add_argument("--title", default=None, help="figure title (default: the result file name)")


def run(args) -> int:
    from irhandeye.formats.files import check_not_an_input
    from irhandeye.result_json import read_result

    try:
        from irhandeye.plot import figure_format, import_pyplot, plot_result

        import_pyplot()
    except ModuleNotFoundError:
        raise HandeyeError("matplotlib is not installed (pip install 'handeye[plot]' or pip install matplotlib)") \
            from None
    figure_format(args.out, "--out")  # the path and its suffix, before reading anything
    check_not_an_input(args.out, [args.result], "--out")
    res = read_result(args.result)
    title = " ".join((args.title or str(args.result)).split())  # one line (matplotlib reads $...$ as math)
    if len(title) > 200:
        title = title[:197] + "..."
    plot_result(res, args.out, title=title.replace("$", r"\$"))
    print(f"report        {args.out}")
    return 0
