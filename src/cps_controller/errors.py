"""The project's exception tree.

Every error raised by cps-controller derives from :class:`CpsError` and also from the builtin
that matches its meaning, so callers may catch either::

    CpsError
     +-- ConfigError          (ValueError)    a parameter file, value or override is wrong
     +-- ValveMapError        (ValueError)    a valve map file is missing, malformed or not monotone
     +-- ContractError        (ValueError)    the DBC or the role mapping does not fit the contract
     +-- ScenarioError        (ValueError)    a scenario file is wrong
     +-- BusError             (OSError)       a CAN backend could not be opened or failed
     |    +-- BusUnavailableError             the backend does not exist on this host
     +-- LogFileError         (OSError)       a CAN log cannot be read or written
     +-- OutputError          (OSError)       an output file or folder cannot be written
     +-- InvariantViolation   (AssertionError) a safety invariant was broken (simulate/replay)

Errors are raised only during set-up and teardown; inside a control cycle faults become flags,
counters and events.
"""

from __future__ import annotations


class CpsError(Exception):
    """Root of every error cps-controller raises on purpose."""


class ConfigError(CpsError, ValueError):
    """A configuration file, a value in it or a ``--set`` override is invalid."""


class ValveMapError(CpsError, ValueError):
    """A valve characteristic map cannot be loaded, is malformed or cannot be inverted."""


class ContractError(CpsError, ValueError):
    """The DBC file or the signal-role mapping does not satisfy the CAN contract."""


class ScenarioError(CpsError, ValueError):
    """A scenario file or scenario override is invalid."""


class BusError(CpsError, OSError):
    """A CAN bus backend could not be opened, or failed while in use."""


class BusUnavailableError(BusError):
    """The requested CAN backend does not exist on this host (e.g. no SocketCAN in the kernel)."""


class LogFileError(CpsError, OSError):
    """A CAN log file cannot be read or written; the message names the file and position."""


class OutputError(CpsError, OSError):
    """An output (file or folder) cannot be written, or would overwrite an input; the message
    names the path and the reason."""


class InvariantViolation(CpsError, AssertionError):
    """A safety invariant was violated during a simulation or replay."""
