"""Benchmark offline replay against bare ``can.LogReader`` iteration of the same log.

Generates a lockstep-style log (default 10 minutes at the configured period: chamber and
position every cycle, supply and joystick every 10 ms, the controller's currents every cycle and
status every 10 ms), then times (1) iterating it with ``can.LogReader`` and (2) a full offline
replay to an output file. Prints one JSON object. Uses the real core when it is importable, else
the tests' stand-in controller (reported as ``controller``).

    .venv/bin/python tools/bench_replay.py [--minutes 10] [--suffix .blf] [--keep DIR]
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
    args = parser.parse_args()
    cfg = load_config(args.config)
    cycles = round(args.minutes * 60.0 / cfg.cycle.period_s)
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench_replay_"))
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / f"bench{args.suffix}"
    t0 = time.perf_counter()
    record_log(log, cfg, cycles=cycles)
    generate_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    frames = sum(1 for _ in can.LogReader(log))
    read_s = time.perf_counter() - t0

    try:
        from cps_controller.replay.parts import build_parts
        parts = build_parts(cfg)
        controller = "core"
    except Exception:  # the core not in this tree yet: measure the shell with the stand-in
        parts = stand_in_parts(cfg)
        controller = "stand_in"
    engine = OfflineReplay(parts)
    source = open_log(log)
    with open_writer(folder / f"out{args.suffix}") as writer:
        t0 = time.perf_counter()
        result = engine.run(source, writer.write)
        replay_s = time.perf_counter() - t0
    span_s = result.span_s
    print(json.dumps({
        "log": str(log), "format": args.suffix, "controller": controller,
        "log_span_s": round(span_s, 3), "frames": frames, "cycles": result.cycles,
        "generate_s": round(generate_s, 3),
        "logreader_s": round(read_s, 3), "logreader_frames_per_s": round(frames / read_s),
        "replay_s": round(replay_s, 3), "replay_frames_per_s": round(frames / replay_s),
        "replay_speed_factor": round(span_s / replay_s, 1),
        "replay_over_logreader": round(replay_s / read_s, 2),
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
