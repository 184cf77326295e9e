"""cps-controller: the Cybernetic Proportional System of Kogler et al. (Actuators 2023, 12, 370).

One differential cylinder, four 2/2 proportional seat-type valves (PA, AT, PB, BT), a fixed
1.5 ms cycle over CAN. The pure control core lives in :mod:`cps_controller.core`; the shell
(CAN ports, runtime, replay, CLI) wires it to buses, clocks and files.
"""

__version__ = "0.1.0"
