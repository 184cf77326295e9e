"""Replay of recorded CAN logs: offline re-run, comparison, live playback.

``sources`` reads logs robustly by suffix, ``offline`` re-runs the core on the log's clock,
``compare`` measures how the re-run differs from the recorded outputs, ``writers`` writes output
by suffix, ``summary`` reports, ``playback`` plays a log onto a live bus.
"""
