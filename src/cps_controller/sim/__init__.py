"""Lockstep simulation: the controller and the simulated excavator over python-can's virtual bus.

- :mod:`.scenario`: scenario files (what the operator does, loads, scripted faults), found by name;
- :mod:`.machine`: the simulated machine of a scenario (plant, node, operator, energy meter);
- :mod:`.lockstep`: the cycle-by-cycle run on a simulated clock, and its result;
- :mod:`.report`: the result's series and summary, written to files;
- :mod:`.injection`: faults injected between the nodes or inside the machine (``--inject``);
- :mod:`.live_plant`: the machine in real time on a live bus (the ``plant`` command's body);
- :mod:`.plots`: the paper-like figure.
"""
