"""Subcommands of the distributed runtime: ``flockz agent``, ``sim-node``, ``record``, ``replay``,
``up``, ``study`` and ``analyze``.

Each is a thin front over the module that implements it (:mod:`flockz.agent`,
:mod:`flockz.simnode`, :mod:`flockz.recorder`, :mod:`flockz.replay`, :mod:`flockz.launcher`,
:mod:`flockz.study`); heavy imports happen only when a command runs, so that ``flockz --help``
stays fast. Every process takes ``--connect`` / ``--listen`` endpoints or a Zenoh config file, so
that the pieces can run on different machines.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path
from typing import Any


def _agent(args: argparse.Namespace) -> int:
    from flockz import agent

    return agent.main(args)


def _sim_node(args: argparse.Namespace) -> int:
    from flockz import simnode

    return simnode.main(args)


def _up(args: argparse.Namespace) -> int:
    from flockz import launcher

    return launcher.main(args)


def _study(args: argparse.Namespace) -> int:
    from flockz import study

    return study.main(args)


def _record(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from flockz import keys, mcaplog, recorder, transport
    from flockz.simnode import (
        cpu_seconds,
        install_stop_signals,
        log_line,
        max_rss_kb,
        watch_parent,
        write_stats,
    )

    try:
        keys.check_swarm(args.swarm)
    except keys.KeyExprError as exc:
        log_line("record", str(exc))
        return 2
    if args.split_minutes is not None and not args.split_minutes > 0:
        log_line("record", f"--split-minutes must be a positive number of minutes, not {args.split_minutes}")
        return 2
    if args.max_queue < 1:
        log_line("record", f"--max-queue must be at least 1, not {args.max_queue}")
        return 2
    stop = threading.Event()
    install_stop_signals(stop)
    watch_parent(stop)
    name, attachments = None, {}
    if args.scenario is not None:
        path = Path(args.scenario)
        if path.exists():
            name, attachments = path.stem, {mcaplog.SCENARIO_ATTACHMENT: path.read_bytes()}
        else:
            from flockz.scenario import Scenario, ScenarioError

            try:
                sc = Scenario.builtin(args.scenario)
            except ScenarioError as exc:
                log_line("record", str(exc))
                return 2
            name, attachments = sc.name, {mcaplog.SCENARIO_ATTACHMENT: sc.to_toml().encode()}
        try:
            import tomllib

            parsed = tomllib.loads(attachments[mcaplog.SCENARIO_ATTACHMENT].decode())
            name = parsed.get("name", name) if isinstance(parsed.get("name"), str) else name
        except (ValueError, UnicodeDecodeError):
            pass
    ready = threading.Event()

    def announce() -> None:
        if ready.wait() and not args.quiet:
            log_line("record", f"recording {keys.all_keys(args.swarm)} to {args.out}")

    threading.Thread(target=announce, daemon=True).start()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    stats = recorder.run_recorder(
        args.out, args.swarm, **transport.session_kwargs(args), stop_event=stop,
        metadata=mcaplog.run_metadata(args.swarm, name, args.seed), attachments=attachments,
        n_agents=args.n_agents, n_intruders=args.n_intruders, ready_event=ready, linger=args.linger,
        max_queue=args.max_queue,
        split_after=None if args.split_minutes is None else 60.0 * args.split_minutes,
    )
    figures: dict[str, Any] = {"role": "recorder", **asdict(stats), "messages": stats.messages,
                               "max_rss_kb": max_rss_kb(), "cpu_s": cpu_seconds()}
    write_stats(args.stats, figures)
    rejected = sum(sum(r.values()) for r in stats.rejections.values())
    if not args.quiet:
        log_line("record", f"{stats.messages} messages to {args.out}, {rejected} rejected"
                 + (f", lost agents {stats.lost_agents}" if stats.lost_agents else ""))
    return 0


def _replay(args: argparse.Namespace) -> int:
    from flockz import replay, transport

    count = replay.replay(args.log, args.rate, **transport.session_kwargs(args), topics=args.topics,
                          include_events=args.include_events, wait_matching=args.wait_matching)
    print(f"flockz replay: {count} messages published from {args.log}", file=sys.stderr)
    return 0


def _analyze(args: argparse.Namespace) -> int:
    from flockz import mcaplog
    from flockz.commands import format_summary
    from flockz.figures import plot_run
    from flockz.runlog import link_report, result_from_mcap

    resample = {"auto": None, "yes": True, "no": False}[args.resample]
    try:
        result, info = result_from_mcap(args.log, resample=resample, rate=args.rate)
    except (OSError, ValueError) as exc:
        print(f"flockz analyze: {exc}", file=sys.stderr)
        return 2
    log = mcaplog.summarize_log(args.log)
    sc = result.scenario
    print(f"{args.log}: {log.message_count} messages on {len(log.topics)} topics"
          + (" (truncated: the writer did not finish)" if log.truncated else ""))
    print(f"{sc.name}: N = {sc.agents}, {info['span_s']:.1f} s of telemetry at {info['raw_rate_hz']:.3g} Hz"
          + (f", resampled at {args.rate:g} Hz (Akima + Savitzky-Golay)" if info["resampled"] else "")
          + f", preset {sc.preset}, seed {result.seed}")
    print(format_summary(result.summary))
    links = link_report(args.log)
    if links is not None:
        print(f"  links (each agent's last diagnostics, tick {links['tick']}): {links['agents']} agents, "
              f"{links['links']} links; {links['delivered']} delivered, {links['dropped']} dropped "
              f"({100 * links['dropped_fraction']:.1f} %), {links['late']} late")
    recorder_meta = log.metadata.get("flockz.recorder", {})
    if recorder_meta:
        lost = json.loads(recorder_meta.get("lost_agents", "[]"))
        print(f"  recorder: {recorder_meta.get('messages', '?')} messages, "
              f"{recorder_meta.get('rejected', '0')} rejected" + (f", lost agents {lost}" if lost else ""))
    out = Path(args.out) if args.out else Path(args.log).with_suffix("")
    out.parent.mkdir(parents=True, exist_ok=True)
    png = plot_run(result, out.with_name(out.name + ".png"))
    summary_path = out.with_name(out.name + ".summary.json")
    text = json.dumps({"summary": result.summary, "log": info, "links": links}, indent=1, default=str)
    summary_path.write_text(text + "\n")
    print(f"wrote {png}, {summary_path}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the distributed runtime's subcommands to the ``flockz`` command line."""
    from flockz import transport

    p = sub.add_parser(
        "up", help="launch a local swarm: embedded router, sim, N agent processes, recorder",
        description="Launch a whole swarm on this machine: an embedded Zenoh router, the sim node, "
        "N agent processes and (with --record) the recorder; show a live status line; print the "
        "run summary and write the figures at the end. Ctrl-C or any child's failure stops every "
        "process.")
    _launcher_arguments(p)
    p.set_defaults(func=_up)

    p = sub.add_parser(
        "agent", help="run one agent process (onboard brain) of a swarm",
        description="One agent: subscribes to its vehicle's telemetry, its peers' broadcasts, the "
        "intruders, the gain schedule and the clock; runs the link model and the decision in Rust; "
        "publishes its command, its broadcast and its diagnostics. Gets the run's setup from the sim.")
    from flockz.agent import add_arguments as agent_arguments

    agent_arguments(p)
    p.set_defaults(func=_agent)

    p = sub.add_parser(
        "sim-node", help="run the sim of a swarm: dynamics, wind, GPS, intruders, schedule, clock",
        description="The sim node: waits for the agents (liveliness), then flies the scenario "
        "with the lockstep or realtime clock, and notices lost agents.")
    from flockz.simnode import add_arguments as sim_arguments

    sim_arguments(p)
    p.set_defaults(func=_sim_node)

    p = sub.add_parser(
        "record", help="record everything of a swarm to an MCAP file",
        description="Record every message under flockz/<swarm>/** to one MCAP file, with the run "
        "metadata and the scenario as an attachment; invalid messages are counted, not kept. "
        "Stops on SIGINT / SIGTERM after what is still on its way has arrived.")
    from flockz.recorder import DEFAULT_MAX_QUEUE

    p.add_argument("out", help="MCAP file to write")
    p.add_argument("--swarm", default="demo", help="swarm name (default demo)")
    p.add_argument("--scenario", help="scenario TOML (or bundled name) to attach")
    p.add_argument("--seed", type=int, help="seed, for the run metadata")
    p.add_argument("--n-agents", type=int, help="swarm size (ids beyond it are invalid)")
    p.add_argument("--n-intruders", type=int, help="intruder count (indices beyond it are invalid)")
    p.add_argument("--linger", type=float, default=1.0,
                   help="on stop, go on until nothing has arrived for this many seconds (default 1)")
    p.add_argument("--max-queue", type=int, default=DEFAULT_MAX_QUEUE,
                   help="samples that may wait to be written; when full, Zenoh waits for the writer "
                        f"(default {DEFAULT_MAX_QUEUE})")
    p.add_argument("--split-minutes", type=float, metavar="M",
                   help="start a new file every M minutes (OUT.mcap, OUT.001.mcap, ...; for flights of "
                        "hours, so that no file's index grows without bound); analyze and replay "
                        "given OUT.mcap read them all")
    p.add_argument("--stats", metavar="JSON", help="write the recorder's figures here at exit")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    transport.add_session_args(p)
    p.set_defaults(func=_record)

    p = sub.add_parser(
        "replay", help="republish a recorded run on Zenoh with its original timing",
        description="Republish every message of an MCAP log on its key, in order, with the "
        "original spacing of the receive times divided by --rate.")
    p.add_argument("log", help="MCAP file recorded by flockz")
    p.add_argument("--rate", type=float, default=1.0,
                   help="speed-up factor; 0 or inf = as fast as possible (default 1)")
    p.add_argument("--topic", action="append", dest="topics", help="replay only this key (repeatable)")
    p.add_argument("--include-events", action="store_true", help="also republish the events topic")
    p.add_argument("--wait-matching", type=float, default=2.0,
                   help="seconds to wait for a subscriber before the first message (default 2)")
    transport.add_session_args(p)
    p.set_defaults(func=_replay)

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
    p.set_defaults(func=_analyze)

    p = sub.add_parser(
        "study", help="latency / loss studies over a grid",
        description="Studies of the communication links.")
    study_sub = p.add_subparsers(dest="study", metavar="STUDY", required=True, help="the study to run")
    q = study_sub.add_parser(
        "comms", help="polarization, dispersion, d_min and collisions against latency and loss",
        description="Run a scenario over a grid of link latencies L0 and loss probabilities "
        "(Bernoulli unless --loss-model says otherwise) and seeds, with the batch engine (default) or "
        "through agent processes (--distributed), and write a CSV table and a heatmap figure.")
    from flockz.study import add_arguments as study_arguments

    study_arguments(q)
    q.set_defaults(func=_study)


def _launcher_arguments(p: argparse.ArgumentParser) -> None:
    from flockz.launcher import add_arguments

    add_arguments(p)


def main(argv: list[str] | None = None) -> int:
    """Only these subcommands, without the rest of the ``flockz`` command line: what the launcher
    runs in each child process, so that a child imports no more than it needs."""
    parser = argparse.ArgumentParser(prog="python -m flockz.commands_distributed",
                                     description=__doc__.split("\n\n")[0])
    register(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
