"""The plant faults of a run, tick by tick: which are in force, and what they make of the plant together.

A kind's plant side builds a :class:`PlantFaultSchedule` from its scenario (:meth:`PlantFaultSchedule.of`:
None when the scenario has no plant fault, so the side's per-tick cost is one ``is not None``) and asks it
once per tick, before the plant's step over [k, k+1) (:meth:`PlantFaultSchedule.at`). The schedule
answers only at a tick where a fault starts or ends, with the :class:`PlantChange` of every fault then in
force; faults at work together combine (extra loads add, factors multiply). It records each start and each
end the run reaches in the run's :class:`~harness.faults.record.FaultRecord`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from harness.faults.record import IN_PLANT, FaultRecord
from harness.faults.spec import FaultSpec


@dataclass(frozen=True)
class PlantChange:
    """What the plant faults in force make of the plant: its own values are 1, 0 and 1."""

    inertia_factor: float = 1.0   # inertia_step: J x factor
    load_nm: float = 0.0          # load_step: load torque added to the scenario's
    supply_factor: float = 1.0    # dc_bus_dip: the converter's supply x factor


NO_CHANGE = PlantChange()


def _combined(specs: list[FaultSpec]) -> PlantChange:
    inertia, load_nm, supply = 1.0, 0.0, 1.0
    for spec in specs:
        if spec.kind == "inertia_step":
            inertia *= spec.params["factor"]
        elif spec.kind == "load_step":
            load_nm += spec.params["load_nm"]
        elif spec.kind == "dc_bus_dip":
            supply *= spec.params["factor"]
    return PlantChange(inertia, load_nm, supply)


def describe(spec: FaultSpec) -> str:
    """A fault's start in the record's words: ``inertia x2 from here``."""
    if spec.kind == "inertia_step":
        return f"inertia x{spec.params['factor']:g} from here"
    if spec.kind == "load_step":
        return f"load {spec.params['load_nm']:+g} N.m from here"
    return f"supply x{spec.params['factor']:g} from here"


class PlantFaultSchedule:
    """The windows of a run's plant faults, asked once a tick, ticks in increasing order.

    ``plant`` names the plant in the record's ``frame`` column (``pmsm_drive``, ``rl_load``).
    """

    def __init__(self, specs: tuple[FaultSpec, ...], period_s: float, record: FaultRecord | None,
                 plant: str) -> None:
        self.specs = tuple(spec for spec in specs if spec.family == "plant")
        self.record = record
        self.plant = plant
        self.windows = [spec.ticks(period_s) for spec in self.specs]
        #: the ticks where something starts or ends, in order
        self._events = sorted({tick for window in self.windows for tick in window if not math.isinf(tick)})
        self._next = 0        # index into _events of the next tick to act on
        self.change = NO_CHANGE

    @classmethod
    def of(cls, scenario, record: FaultRecord | None, plant: str) -> PlantFaultSchedule | None:
        """The schedule of ``scenario``'s plant faults, or None if it has none."""
        if not any(spec.family == "plant" for spec in scenario.faults):
            return None
        return cls(scenario.faults, scenario.control_period_s, record, plant)

    def active(self, tick: int) -> list[FaultSpec]:
        """The plant faults in force over [tick, tick + 1)."""
        return [spec for spec, (first, end) in zip(self.specs, self.windows) if first <= tick < end]

    def at(self, tick: int) -> PlantChange | None:
        """The change in force from ``tick`` on if it is not the one of the last tick asked (a fault starts
        or ends at ``tick``, or between the last tick asked and it), else None; records the starts and ends."""
        events = self._events
        if self._next >= len(events) or tick < events[self._next]:
            return None
        since = events[self._next - 1] if self._next else -1   # the last tick acted on
        while self._next < len(events) and events[self._next] <= tick:
            self._next += 1
        record = self.record
        if record is not None:
            for spec, (first, end) in zip(self.specs, self.windows):
                if since < first <= tick < end:
                    record.injected(spec, tick, IN_PLANT, self.plant, describe(spec))
                elif first <= since < end <= tick:
                    record.injected(spec, tick, IN_PLANT, self.plant, "ends")
        change = _combined(self.active(tick))
        if change == self.change:
            return None
        self.change = change
        return change
