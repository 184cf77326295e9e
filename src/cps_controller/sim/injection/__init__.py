"""Fault injection for the lockstep simulation: the spec grammar (:mod:`.grammar`, text only, and
:mod:`.spec`, the parser), bus faults (:mod:`.bus`), the run's plan (:mod:`.plan`).

Faults act on frames between the nodes (:mod:`.bus`) or inside the machine
(:mod:`cps_controller.plant.machine_faults`), never inside the controller. Import from the
submodules: this file stays import-free so that ``simulate --help`` can show the grammar
without loading the CAN stack.
"""
