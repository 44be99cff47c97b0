"""Your own controller in the loop: the interface the bench's controller node calls, for each kind of loop.

A controller ("a law") is any object with ``reset`` and ``update``; the bench's
controller node (:mod:`harness.loop.node`) does the CAN side: it decodes each
feedback frame, calls ``update`` once for it, and sends the answer (and the
telemetry, if the law gives it) with the feedback's counter echoed; it calls
``reset`` at the bench's START and RESET. The node runs in the bench's own
process (inline in lockstep, a thread in realtime, on python-can's virtual
bus) or in a child process on any other bus (the law is pickled and loaded
there). ``docs/api.md`` shows both, and ``examples/laws/`` has one.

The bench's reference controllers have the same interface
(:class:`harness.controllers.speed.SpeedLoopController`); a law you write
sees the raw reference (the reference strategies put eq (10)'s pre-filter in
front of their PI: do the same in yours if you want it).
"""

from __future__ import annotations

import importlib
import inspect
import math
import os
import pickle
import re
import sys
from typing import Any, NamedTuple, Protocol, runtime_checkable

from harness.controllers.foc import FocOutput
from harness.controllers.speed.base import PiOutput
from harness.errors import LawError

LABEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


@runtime_checkable
class SpeedLaw(Protocol):
    """A speed controller: the speed loop of Espina et al. Fig. 1 (``kind = "speed_loop"``).

    ``update`` is one sample, every control period: the speed reference and the measured speed in rad/s
    (``SpeedReference.SpeedRef`` and ``Feedback.Speed``), and it returns the torque command in N.m
    (``Command.TorqueRef``: the plant applies it after the scenario's command delay, clipped to its torque
    limit), as a float, or as a :class:`~harness.controllers.speed.base.PiOutput` to send its telemetry too
    (``ControllerTelemetry``: the integrator, the output before saturation, whether it saturated; the trace's
    ``integrator_nm``, ``unsaturated_output_nm`` and ``saturated`` columns, else left empty).
    """

    def reset(self, speed_ref_rad_s: float) -> None:
        """Clear the controller's state (START, RESET); the newest speed reference is given."""

    def update(self, speed_ref_rad_s: float, speed_rad_s: float) -> float | PiOutput:
        """One sample: the torque command in N.m (or it with its telemetry)."""


@runtime_checkable
class FocLaw(Protocol):
    """The whole cascade of Espina et al. Fig. 1, the speed PI over the d and q current PIs (``kind = "foc"``).

    ``update`` is one sample of the current loop, every control period: the speed reference in rad/s
    (``FocReference.SpeedRef``), the measured speed in rad/s and the d and q currents in A (``FocFeedback``), and
    it returns the dq voltage reference in V (``VoltageCommand.Vd``, ``Vq``: the converter scales a vector beyond
    its limit onto it) as two floats, or as a :class:`~harness.controllers.foc.FocOutput` to send its telemetry
    too (``FocTelemetry``: the three integrators, iq*, the saturation flags). Speed mode only: in current mode
    (Fig. 3) the bench runs its reference controllers.
    """

    def reset(self, speed_ref_rad_s: float) -> None:
        """Clear the controller's state (START, RESET); the newest speed reference is given."""

    def update(self, speed_ref_rad_s: float, speed_rad_s: float, id_a: float,
               iq_a: float) -> tuple[float, float] | FocOutput:
        """One sample: the dq voltage reference in V (or it with its telemetry)."""


class PhaseOutput(NamedTuple):
    """One sample of a phase-current law with its telemetry (``PhaseControllerTelemetry``)."""

    commands_v: tuple[float, float, float]   # phase voltages a, b, c (PhaseVoltageCommand)
    outputs_v: tuple[float, float, float]    # each phase's output y before saturation, in its own unit
    saturated: tuple[bool, bool, bool]


@runtime_checkable
class PhaseCurrentLaw(Protocol):
    """Three phase-current controllers: Ghoshal and John's loop (``kind = "phase_current"`` or ``open_loop``).

    ``update`` is one sample: the three reference and measured phase currents in A
    (``PhaseCurrentReference``, ``PhaseCurrents``), and it returns the three phase voltage commands in V
    (``PhaseVoltageCommand``) as a sequence of floats, or as a :class:`PhaseOutput` to send its telemetry too.
    """

    def reset(self) -> None:
        """Clear the controllers' states (START, RESET)."""

    def update(self, references_a: tuple[float, float, float],
               currents_a: tuple[float, float, float]) -> tuple[float, float, float] | PhaseOutput:
        """One sample: the phase voltage commands in V (or them with the telemetry)."""


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def torque_command_nm(value: Any) -> float:
    """A speed law's answer as a finite float (N.m); LawError (one line) for anything else."""
    if _finite(value):
        return float(value)
    raise LawError(f"the controller's update returned {value!r}: expected a finite torque command in N.m "
                   "(a float) or a PiOutput")


def speed_telemetry(out: PiOutput) -> tuple[float, float, float, bool]:
    """A speed law's PiOutput checked: (command N.m, unsaturated N.m, integrator N.m, saturated); LawError."""
    if not all(_finite(value) for value in out[:3]):
        raise LawError(f"the controller's update returned {out!r}: a PiOutput's output, unsaturated_output and "
                       "integrator must be finite numbers (N.m)")
    return float(out.output), float(out.unsaturated_output), float(out.integrator), bool(out.saturated)


def dq_commands_v(value: Any) -> tuple[float, float]:
    """A FOC law's answer (two finite floats: vd, vq in V); LawError (one line) for anything else."""
    try:
        vd, vq = value
        if _finite(vd) and _finite(vq):
            return float(vd), float(vq)
    except (TypeError, ValueError):
        pass
    raise LawError(f"the controller's update returned {value!r}: expected the dq voltage reference, two finite "
                   "numbers in V, or a FocOutput")


def foc_telemetry(out: FocOutput) -> FocOutput:
    """A FOC law's FocOutput checked: every number finite; LawError (one line)."""
    if not all(_finite(value) for value in out[:6]):
        raise LawError(f"the controller's update returned {out!r}: a FocOutput's voltages, iq_ref and integrators "
                       "must be finite numbers")
    return out


def phase_commands_v(value: Any, what: str = "three finite phase voltages in V or a PhaseOutput") -> tuple[float, float, float]:
    """Three finite floats (a phase law's voltages, V); LawError (one line) naming ``what`` was expected."""
    try:
        a, b, c = value
        if _finite(a) and _finite(b) and _finite(c):
            return float(a), float(b), float(c)
    except (TypeError, ValueError):
        pass
    raise LawError(f"the controller's update returned {value!r}: expected {what}")


def phase_telemetry(out: PhaseOutput) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[bool, ...]]:
    """A phase law's PhaseOutput checked: (commands V, outputs V, three saturated flags); LawError."""
    commands = phase_commands_v(out.commands_v, "a PhaseOutput whose commands_v are three finite voltages (V)")
    outputs = phase_commands_v(out.outputs_v, "a PhaseOutput whose outputs_v are three finite numbers (V)")
    try:
        saturated = tuple(bool(flag) for flag in out.saturated)
    except TypeError:
        saturated = ()
    if len(saturated) != 3:
        raise LawError(f"the controller's update returned {out!r}: a PhaseOutput's saturated is three flags")
    return commands, outputs, saturated


#: what ``reset`` is called with, by interface (a phase law handed to a speed loop fails here, not at START)
RESET_ARGUMENTS = {"SpeedLaw": (0.0,), "PhaseCurrentLaw": (), "FocLaw": (0.0,)}
#: what ``update`` is called with, by interface (two arguments unless named here)
UPDATE_ARGUMENTS = {"FocLaw": (0.0, 0.0, 0.0, 0.0)}


def check_law(law: Any, interface: type) -> None:
    """LawError (one line) unless ``law`` has the interface's ``reset`` and ``update``, callable with its
    arguments."""
    missing = [name for name in ("reset", "update") if not callable(getattr(law, name, None))]
    if missing:
        raise LawError(f"{type(law).__name__} is not a {interface.__name__}: it has no "
                       f"{' or '.join(missing)} method (harness.controllers.interface)")
    for name, arguments in (("reset", RESET_ARGUMENTS[interface.__name__]),
                            ("update", UPDATE_ARGUMENTS.get(interface.__name__, (0.0, 0.0)))):
        try:
            inspect.signature(getattr(law, name)).bind(*arguments)
        except TypeError as err:
            raise LawError(f"{type(law).__name__}.{name} does not take what a {interface.__name__}'s does "
                           f"({len(arguments)} argument(s)): {err}") from None
        except ValueError:  # no signature to look at (a builtin): its call will say
            pass


def check_picklable(law: Any) -> None:
    """LawError (one line) unless ``law`` can go to a controller process: pickled, its class importable
    there (not defined in ``__main__``, which the child does not run)."""
    if type(law).__module__ == "__main__":
        raise LawError(f"the controller {type(law).__name__} is defined in __main__, which a controller process "
                       "cannot import: define its class in a module of its own, or run it in this process "
                       "(on the virtual bus)")
    law_bytes(law)


def law_label(law: Any, label: str | None = None) -> str:
    """The name a law's run is reported and filed under: ``label``, else the law's ``name`` attribute, else
    its class's name; LawError unless it is a file-name-safe word (letters, digits, ``_ . -``)."""
    label = label or getattr(law, "name", None) or type(law).__name__
    if not isinstance(label, str) or not LABEL.fullmatch(label):
        raise LawError(f"a controller's label {label!r}: expected up to 64 letters, digits, '_', '.' or '-', "
                       "starting with a letter or digit")
    return label


def load_law(spec: str, scenario: Any) -> Any:
    """``MODULE:FACTORY`` (``hil run --law``): MODULE imported (from the current folder too, as ``python -m``
    would), ``FACTORY(scenario)`` called; the law it returns. LawError (one line) if the module cannot be
    imported, has no such callable, or it returns nothing; what the factory raises is the law's own error."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise LawError(f"--law {spec!r}: expected MODULE:FACTORY (e.g. examples.laws.back_calculation:from_scenario)")
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # ImportError, or the module's own error as it runs (a SyntaxError, ...)
        raise LawError(f"--law {spec}: cannot import {module_name}: {type(err).__name__}: {err}") from err
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise LawError(f"--law {spec}: {module_name} has no callable {attr}" if factory is not None
                       else f"--law {spec}: {module_name} has no {attr}")
    try:
        law = factory(scenario)
    except TypeError as err:
        raise LawError(f"--law {spec}: {attr}(scenario) failed: {err}") from err
    if law is None:
        raise LawError(f"--law {spec}: {attr}(scenario) returned None, not a controller")
    return law


def law_bytes(law: Any) -> bytes:
    """``law`` pickled for a controller process; LawError (one line) if it cannot be."""
    try:
        return pickle.dumps(law)
    except (pickle.PicklingError, TypeError, AttributeError) as err:
        raise LawError(f"the controller {type(law).__name__} cannot be pickled for a controller process "
                       f"({err}): define its class at a module's top level, or run it in this process "
                       "(on the virtual bus)") from err


def read_law(data: bytes) -> Any:
    """The law :func:`law_bytes` pickled, in the controller process the bench started: ``data`` comes only
    over that process's stdin, a pipe the bench alone holds (never a file another could have written);
    its class is imported as the bench's process imported it."""
    try:
        return pickle.loads(data)
    except (pickle.UnpicklingError, ImportError, AttributeError, EOFError) as err:
        raise LawError(f"cannot load the controller the bench sent: {err}") from err
