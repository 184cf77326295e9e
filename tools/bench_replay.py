"""Benchmark offline replay against bare ``can.LogReader`` iteration of the same log.

Generates a lockstep-style log (default 10 minutes at the configured period: chamber and
position every cycle, supply and joystick every 10 ms, the controller's currents every cycle and
status every 10 ms), then times (1) iterating it with ``can.LogReader`` (the baseline), (2) for
BLF, reading it with the native batch reader (``fast_read_s``), and (3) a full offline replay to
an output file the way ``cps-controller replay`` does it (the batch path for BLF, reported as
``reader``). ``--reference`` also times the python-can path (``OfflineReplay`` over
``LogSource``) in the same run. Prints one JSON object. Uses the real core when it is
importable, else the tests' stand-in controller (reported as ``controller``).

    .venv/bin/python tools/bench_replay.py [--minutes 10] [--suffix .blf] [--keep DIR]
        [--reuse] [--reference]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from cps_controller.config import load_config  # noqa: E402
from cps_controller.replay.batched import FastOfflineReplay, fast_path_unavailable  # noqa: E402
from cps_controller.replay.blf_batch import open_blf_batches  # noqa: E402
from cps_controller.replay.build import build_parts  # noqa: E402
from cps_controller.replay.offline import OfflineReplay  # noqa: E402
from cps_controller.replay.sources import open_log  # noqa: E402
from cps_controller.replay.writers import open_writer  # noqa: E402
from test_replay_offline import record_log, stand_in_parts  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--suffix", default=".blf")
    parser.add_argument("--config", type=Path, default=ROOT / "config" / "paper_simulation.toml")
    parser.add_argument("--keep", type=Path, help="keep the generated log in this folder")
    parser.add_argument("--reuse", action="store_true",
                        help="with --keep: use the log generated there before, if any")
    parser.add_argument("--reference", action="store_true",
                        help="also time the python-can replay path")
    args = parser.parse_args()
    cfg = load_config(args.config)
    cycles = round(args.minutes * 60.0 / cfg.cycle.period_s)
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench_replay_"))
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / f"bench{args.suffix}"
    t0 = time.perf_counter()
    if not (args.reuse and log.exists()):
        record_log(log, cfg, cycles=cycles)
    generate_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    frames = sum(1 for _ in can.LogReader(log))
    read_s = time.perf_counter() - t0
    fast_read_s = None
    if args.suffix == ".blf":
        t0 = time.perf_counter()
        fast_frames = sum(batch.frames for batch in open_blf_batches(log))
        fast_read_s = time.perf_counter() - t0
        assert fast_frames == frames, (fast_frames, frames)

    try:
        parts = build_parts(cfg)
        controller = "core"
    except Exception:  # the core not in this tree yet: measure the shell with the stand-in
        parts = stand_in_parts(cfg)
        controller = "stand_in"
    fast = args.suffix == ".blf" and fast_path_unavailable(parts) is None
    with open_writer(folder / f"out{args.suffix}") as writer:
        t0 = time.perf_counter()
        if fast:
            result = FastOfflineReplay(parts).run_batches(open_blf_batches(log), writer)
        else:
            result = OfflineReplay(parts).run(open_log(log), writer.write)
        replay_s = time.perf_counter() - t0
    span_s = result.span_s
    report: dict[str, object] = {
        "log": str(log), "format": args.suffix, "controller": controller,
        "reader": "blf_fast" if fast else "python-can",
        "log_span_s": round(span_s, 3), "frames": frames, "cycles": result.cycles,
        "generate_s": round(generate_s, 3),
        "logreader_s": round(read_s, 3), "logreader_frames_per_s": round(frames / read_s),
    }
    if fast_read_s is not None:
        report.update({"fast_read_s": round(fast_read_s, 3),
                       "fast_read_frames_per_s": round(frames / fast_read_s)})
    report.update({
        "replay_s": round(replay_s, 3), "replay_frames_per_s": round(frames / replay_s),
        "replay_speed_factor": round(span_s / replay_s, 1),
        "replay_over_logreader": round(replay_s / read_s, 2),
    })
    if args.reference:
        parts = build_parts(cfg) if controller == "core" else stand_in_parts(cfg)
        with open_writer(folder / f"reference{args.suffix}") as writer:
            t0 = time.perf_counter()
            OfflineReplay(parts).run(open_log(log), writer.write)
            reference_s = time.perf_counter() - t0
        report.update({"reference_replay_s": round(reference_s, 3),
                       "reference_speed_factor": round(span_s / reference_s, 1)})
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
