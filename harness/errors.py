"""The harness's one error hierarchy (after cantools' ``Error`` root).

Every error a user can cause or meet at the bench is a :class:`HilError`; the
CLI prints it as one line and exits non-zero: 2 for an :class:`InputError`
(bad input, as argparse's own usage errors), 1 for the others. Programming
errors stay ordinary exceptions and keep their tracebacks.
"""


class HilError(Exception):
    """Root of every error the bench reports to its user."""


class InputError(HilError):
    """Bad input: an option, a name or a file the bench cannot use (the CLI exits 2)."""


class ScenarioError(InputError):
    """A scenario file is missing, malformed or out of range (names file and key)."""


class BusError(HilError):
    """A CAN bus could not be opened or used."""


class BusOptionError(BusError, InputError):
    """Bus options that name no bus: an unknown interface, a channel without an interface."""


class DbcError(InputError):
    """A DBC file that cannot be loaded, or a message, signal or choice it does not have (names them)."""


class FrameError(HilError):
    """A frame that does not fit its DBC message (wrong length, remote frame), or values that cannot be
    encoded into it (a missing signal, a value that is not a number); names the message and signal."""


class CrcError(FrameError):
    """A protected frame whose E2E CRC is not its payload's (``harness.wire.e2e``)."""


class PlantDiverged(HilError):
    """The emulated plant's state is no longer finite: the run ends there (the fault says which trip)."""


class LockstepTimeout(HilError):
    """The controller did not answer a feedback frame in time (lists what was seen)."""


class ControllerError(HilError):
    """The controller under test misbehaved: died, faulted, or disagreed on the period."""


class LawError(InputError):
    """Your own controller (``harness.controllers.interface``) does not keep the interface: a missing method,
    a command that is not a number, a ``--law`` that cannot be imported, a law that cannot be pickled."""


class RunInterrupted(HilError):
    """The user stopped a run (Ctrl-C); its partial outputs were written."""
