"""What every driver of the control cycle shares (live loop, replay, lockstep simulation).

- :mod:`.parts`: the cycle's parts built from a configuration, once: contract, valve
  characteristic, controller, input and output ports, invariant checker;
- :mod:`.protocols`: the interfaces the drivers program against;
- :mod:`.schedule`: when periodic frames (status) are due on the cycle grid;
- :mod:`.invariants`: the safety invariants checked on every simulated and replayed cycle.
"""
