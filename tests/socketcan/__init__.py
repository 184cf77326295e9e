"""The socketcan suite: the live controller on a kernel CAN stack (vcan0), with can-utils.

Runs where AF_CAN and vcan0 exist (the vcan guest: ``tools/socketcan_ci.sh``); skipped
elsewhere with the reason. A package, so its conftest does not shadow ``tests/conftest.py``.
"""
