"""The soak's short CI version: 20,000 cycles (30 s simulated) of random commands, loads and
faults in lockstep keep every invariant, memory flat and the time grid exact."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import soak


def test_a_short_soak_with_random_faults_has_no_violation_and_flat_memory() -> None:
    """20,000 cycles with a fault every 0.5 s on average: zero invariant violations, bounded
    RSS / allocated-block / tracemalloc growth, every fault family exercised, exact time grid."""
    report = soak.soak(20_000, seed=11, fault_every_s=0.5, trace_cycles=2_000)
    assert report["checks"] == {name: True for name in report["checks"]}, report["checks"]
    assert report["invariant_violations"] == 0, report["invariant_examples"]
    assert report["cycles"] == 20_000
    assert report["faults_injected"] >= 30
    families = {key.split(":")[0] for key in report["fault_families"]}
    assert {"sensor", "drop", "e2e", "valve"} <= families
    assert report["controller_rx"]["bad_crc"] + report["controller_rx"]["repeated_counter"] > 0


def test_random_faults_are_valid_specs_of_bounded_duration() -> None:
    """Every fault the soak draws parses and ends (so the drive can recover between faults)."""
    import random

    from cps_controller.sim.injection.spec import parse_fault

    rng = random.Random(3)
    for k in range(500):
        spec = parse_fault(soak.random_fault(rng, k * 0.1))
        assert spec.end_s < k * 0.1 + 0.51
