"""Commands that read a run back: ``flockz analyze`` (a recording), ``flockz movie`` and ``flockz view``
(any run)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from flockz.exitcodes import EXIT_FAILED, EXIT_OK, EXIT_USAGE


def cmd_analyze(args: argparse.Namespace) -> int:
    from flockz.logs.reader import LogError
    from flockz.logs.runlog import analyze_recording
    from flockz.model.batch import format_summary
    from flockz.model.figures import plot_run

    resample = {"auto": None, "yes": True, "no": False}[args.resample]
    try:
        report = analyze_recording(args.log, resample=resample, rate=args.rate)
    except LogError as exc:
        print(f"flockz analyze: {exc}", file=sys.stderr)
        return exc.exit_code
    for line in report.lines():
        print(line)
    print(format_summary(report.result.summary))
    for line in report.footer_lines():
        print(line)
    out = Path(args.out) if args.out else Path(args.log).with_suffix("")
    out.parent.mkdir(parents=True, exist_ok=True)
    png = plot_run(report.result, out.with_name(out.name + ".png"))
    summary_path = out.with_name(out.name + ".summary.json")
    text = json.dumps({"summary": report.result.summary, "log": report.info, "links": report.links},
                      indent=1, default=str)
    summary_path.write_text(text + "\n")
    print(f"wrote {png}, {summary_path}")
    return EXIT_OK


def cmd_movie(args: argparse.Namespace) -> int:
    from flockz.logs.reader import LogError
    from flockz.logs.runlog import load_run
    from flockz.model.movie import make_movie

    source = Path(args.run)
    try:
        run = load_run(source)
    except LogError as exc:
        print(f"flockz movie: {exc}", file=sys.stderr)
        return exc.exit_code
    try:
        out = make_movie(run, args.output, fps=args.fps, speed=args.speed, tail=args.tail,
                         start=args.start, stop=args.stop)
    except ValueError as exc:
        print(f"flockz movie: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(out)
    return EXIT_OK


def cmd_view(args: argparse.Namespace) -> int:
    from flockz.logs.reader import LogError, open_log
    from flockz.logs.runlog import load_run

    source = Path(args.run)
    try:
        if source.suffix != ".npz" and open_log(source).truncated:
            print(f"flockz view: note: {source} is truncated (the writer did not finish): shown up to "
                  "the cut", file=sys.stderr)
        run = load_run(source)
    except LogError as exc:
        print(f"flockz view: {exc}", file=sys.stderr)
        return exc.exit_code
    try:
        from flockz.model.page import write_page
    except ImportError as exc:
        print(f"flockz view: needs plotly ({exc}): pip install 'flockz[viewer]'", file=sys.stderr)
        return EXIT_FAILED
    try:
        out = write_page(run, args.output, title=args.title)
    except ValueError as exc:
        print(f"flockz view: {source}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(out)
    return EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "analyze", help="metrics and figures of a recorded run (MCAP)",
        description="Read a flockz MCAP log (a distributed recording, or a batch run written by "
        "`flockz sim --record`), compute polarization, dispersion, minimum distance and milling from "
        "the telemetry, sum the links' delivered / dropped / late counts from the agents' "
        "diagnostics, print the summary and draw the run figure. Logs at 1 Hz are resampled as in "
        "the paper (Akima interpolation, Savitzky-Golay velocities).")
    p.add_argument("log", help="MCAP file")
    p.add_argument("--out", help="output stem (default: the log's path without .mcap)")
    p.add_argument("--resample", choices=("auto", "yes", "no"), default="auto",
                   help="resample the telemetry (auto: when it is logged at 1 Hz or slower)")
    p.add_argument("--rate", type=float, default=10.0, help="resampling rate, Hz (default 10)")
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("movie", help="an animated top view of a run (GIF)",
                       description="Animate the top view of a run with tails: the counterpart of "
                       "the paper's supplementary movies. RUN is an .npz written by `flockz sim` or "
                       "an .mcap log.")
    p.add_argument("run", metavar="RUN", help="an .npz from `flockz sim` or an .mcap log")
    p.add_argument("-o", "--output", default="run.gif", help="GIF to write (default run.gif)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second of the GIF (default 10)")
    p.add_argument("--speed", type=float, default=10.0,
                   help="seconds of flight per second of GIF (default 10)")
    p.add_argument("--tail", type=float, default=5.0, help="length of the tails in seconds (default 5)")
    p.add_argument("--start", type=float, help="first time to show, s (default: the start)")
    p.add_argument("--stop", type=float, help="last time to show, s (default: the end)")
    p.set_defaults(func=cmd_movie)

    p = sub.add_parser("view", help="a run as one web page: the swarm in 3D over time, P, D and d_min",
                       description="Write one self-contained HTML file (plotly, its JavaScript inside: no "
                       "network needed) with the swarm in 3D animated over time, tails, a time slider with "
                       "play, pause and speeds, and the P, D and d_min curves with a cursor at the current "
                       "time. RUN is an .npz written by `flockz sim` or `flockz up`, or an .mcap log.")
    p.add_argument("run", metavar="RUN", help="an .npz from `flockz sim`/`flockz up` or an .mcap log")
    p.add_argument("-o", "--output", default="run.html", help="HTML file to write (default run.html)")
    p.add_argument("--title", help="the page's title (default: scenario, N and seed)")
    p.set_defaults(func=cmd_view)
