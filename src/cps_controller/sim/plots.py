"""Figures like the paper's (Figs. 4-6, 9): panels over time from a simulation's time series.

Needs the ``plots`` extra (matplotlib). The series are plain lists keyed as in
:data:`cps_controller.sim.report.SERIES_KEYS`; this module never runs a simulation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from cps_controller.core.types import ControlState

STATE_NAMES = [s.name for s in ControlState]


def write_figure(series: Mapping[str, Sequence[float]], path: Path, title: str) -> None:
    """Write a PNG with velocity, flows, openings, forces, pressures, state and energy panels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = series["t_s"]
    # Fixed margins, not constrained_layout: the layout engine measures every tick label of the
    # seven panels by drawing them, which cost more than drawing the figure itself (issue 18).
    fig, axes = plt.subplots(7, 1, figsize=(10, 16), sharex=True)
    fig.subplots_adjust(left=0.09, right=0.98, top=0.965, bottom=0.035, hspace=0.12)
    fig.suptitle(title)

    ax = axes[0]
    ax.plot(t, series["v_desired_mm_s"], "k--", lw=1, label="desired v_d")
    ax.plot(t, series["v_mm_s"], "C0", lw=1, label="piston v")
    ax.set_ylabel("velocity [mm/s]")
    ax.legend(loc="upper right", fontsize=8)

    ax = axes[1]
    for key, label in [("q_pa_l_min", "q_PA"), ("q_at_l_min", "q_AT"),
                       ("q_pb_l_min", "q_PB"), ("q_bt_l_min", "q_BT")]:
        ax.plot(t, series[key], lw=1, label=label)
    ax.set_ylabel("valve flow [l/min]")
    ax.legend(loc="upper right", fontsize=8, ncol=4)

    ax = axes[2]
    for key, label in [("xi_pa", "V_PA"), ("xi_at", "V_AT"), ("xi_pb", "V_PB"), ("xi_bt", "V_BT")]:
        ax.plot(t, series[key], lw=1, label=label)
    ax.set_ylabel("opening ξ [-]")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(loc="upper right", fontsize=8, ncol=4)

    ax = axes[3]
    ax.plot(t, series["f_load_kn"], "k", lw=1, label="external load")
    ax.plot(t, series["f_estimated_kn"], "C1", lw=1, label="estimated F (Eq. 2)")
    ax.set_ylabel("force [kN]")
    ax.legend(loc="upper right", fontsize=8)

    ax = axes[4]
    for key, label in [("p_a_bar", "p_A"), ("p_b_bar", "p_B"), ("p_s_bar", "p_S"),
                       ("p_t_bar", "p_T")]:
        ax.plot(t, series[key], lw=1, label=label)
    ax.set_ylabel("pressure [bar a]")
    ax.legend(loc="upper right", fontsize=8, ncol=4)

    ax = axes[5]
    ax.step(t, series["state"], where="post", lw=1)
    ax.set_yticks(range(len(STATE_NAMES)), STATE_NAMES)
    ax.set_ylabel("state")

    ax = axes[6]
    ax.plot(t, series["e_cps_kj"], lw=1.2, label="CPS")
    ax.plot(t, series["e_apv_kj"], lw=1, label="APV (4-way)")
    ax.plot(t, series["e_reg_kj"], lw=1, label="REG (Fig. 10)")
    ax.set_ylabel("supply energy [kJ]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper left", fontsize=8)

    for ax in axes:
        ax.grid(True, lw=0.3)
    # zlib level 1: a slightly larger PNG (same pixels) for a fraction of level 6's time.
    fig.savefig(path, dpi=90, pil_kwargs={"compress_level": 1})
    plt.close(fig)
