"""``cps-controller replay LOG``: re-run the controller over a recorded log, or play it live.

Offline (default): ``replay LOG --config FILE [--set k=v ...] [--output OUT] [--summary S.json]
[--compare]``. Live: ``replay LOG --realtime --interface X --channel Y [--speed F] [--loop N]
[--filter IDS]``. Exit status: 0 done (and identical with ``--compare``), 1 ``--compare`` found a
difference or the re-run violated a safety invariant (see invariants.py; the summary names the
rule), 2 bad input (config, unreadable log: after writing what was produced so far).
The log's reader is picked by suffix (:func:`cps_controller.replay.build.open_cycle_source`):
BLF by the native batch reader, other formats by python-can; the one replay engine runs either
with the same result. The summary's ``reader`` names the source (``blf-batch``,
``python-can``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cps_controller.cli.progress import ProgressBar
from cps_controller.config import BusConfig, load_config
from cps_controller.errors import ConfigError
from cps_controller.replay.build import build_parts, open_cycle_source
from cps_controller.replay.offline import DEFAULT_MAX_GAP_S, OfflineReplay, OfflineResult
from cps_controller.replay.outputs import DISCARD
from cps_controller.replay.playback import Player, parse_filter
from cps_controller.replay.sources import LogReadError, LogSource, open_log
from cps_controller.replay.summary import build_summary, compact_text, write_summary
from cps_controller.replay.writers import open_writer

EXIT_OK, EXIT_DIFFERENT, EXIT_BAD_INPUT = 0, 1, 2


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "replay", help="re-run the controller over a recorded CAN log, compare, or play it live")
    parser.add_argument("log", type=Path, help="recorded log: .asc .blf .log .trc .csv (.mf4)")
    parser.add_argument("--config", type=Path, help="parameter file (needed offline)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="what-if override by dotted path (repeatable)")
    parser.add_argument("--output", type=Path, help="output log of the re-run (format by suffix)")
    parser.add_argument("--summary", type=Path, help="write the summary as JSON here")
    parser.add_argument("--compare", action="store_true",
                        help="compare with the recorded controller outputs (exit 1 if different)")
    parser.add_argument("--max-gap-s", type=float, default=DEFAULT_MAX_GAP_S,
                        help="log gaps longer than this are skipped, not cycled through")
    live = parser.add_argument_group("live playback")
    live.add_argument("--realtime", action="store_true", help="play onto a live bus")
    live.add_argument("--interface", help="python-can interface, e.g. socketcan, virtual, remote")
    live.add_argument("--channel", help="channel, e.g. vcan0")
    live.add_argument("--speed", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    live.add_argument("--loop", type=int, default=1, help="passes over the log (0 = forever)")
    live.add_argument("--filter", dest="id_filter", metavar="IDS",
                      help="only these IDs, comma separated (0x123,0x124)")
    parser.set_defaults(func=run_replay)


def run_replay(args: argparse.Namespace) -> int:
    if args.realtime:
        return _run_realtime(args)
    if args.config is None:
        raise ConfigError("replay: --config FILE is needed for an offline re-run")
    cfg = load_config(args.config, args.overrides)
    parts = build_parts(cfg)
    source = open_cycle_source(args.log, parts)
    log = source.log
    assert log is not None  # open_cycle_source always reads from a file
    progress = ProgressBar(1.0, f"replay {args.log.name}")
    replay = OfflineReplay(parts, compare=args.compare, max_gap_s=args.max_gap_s,
                           progress=lambda _t: progress.update(log.fraction_read()))
    error: LogReadError | None = None
    writer = open_writer(args.output) if args.output is not None else None
    try:
        replay.run(source, writer if writer is not None else DISCARD)
    except LogReadError as err:
        error = err
    finally:
        source.close()
        progress.close()
        if writer is not None:
            writer.close()
    result: OfflineResult = replay.result
    if writer is not None:
        result.frames_written = writer.frames_written
    summary = build_summary(args.log, result, output=args.output, truncated=log.truncated,
                            warnings=log.warnings, error=None if error is None else str(error),
                            reader=source.reader)
    if args.summary is not None:
        write_summary(args.summary, summary)
    print(compact_text(summary))
    if error is not None:
        print(f"cps-controller replay: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    status = EXIT_OK
    if args.compare:
        assert result.compare is not None
        if result.compare.verdict == "nothing_to_compare":
            print(f"cps-controller replay: error: {args.log}: --compare: compared 0 current "
                  f"cycles: the log holds no recorded controller outputs (valve-current frames "
                  f"of {parts.contract.message('currents').name}) to compare with",
                  file=sys.stderr)
            return EXIT_BAD_INPUT
        status = EXIT_OK if result.compare.identical else EXIT_DIFFERENT
    if result.invariant_violations:
        print(f"cps-controller replay: {args.log}: the re-run violated a safety invariant "
              f"{result.invariant_violations} times (first: {result.invariant_examples[:1]})",
              file=sys.stderr)
        status = EXIT_DIFFERENT
    return status


def _run_realtime(args: argparse.Namespace) -> int:
    if not args.interface or not args.channel:
        raise ConfigError("replay --realtime needs --interface and --channel")
    from cps_controller.canio.buses import open_bus

    id_filter = parse_filter(args.id_filter)
    bus = open_bus(BusConfig(interface=args.interface, channel=args.channel))
    sources: list[LogSource] = []

    def one_pass() -> LogSource:
        source = open_log(args.log)
        sources.append(source)
        return source

    try:
        player = Player(bus, speed=args.speed, id_filter=id_filter)
        stats = player.play(one_pass, loop=args.loop)
    except LogReadError as err:
        print(f"cps-controller replay: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        for source in sources:
            source.close()
        bus.shutdown()
    print(json.dumps({"log": str(args.log), "frames_sent": stats.frames_sent,
                      "frames_filtered": stats.frames_filtered, "send_errors": stats.send_errors,
                      "passes": stats.passes, "max_late_s": stats.max_late_s,
                      "mean_late_s": stats.mean_late_s}))
    return EXIT_OK
