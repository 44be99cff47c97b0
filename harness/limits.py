"""What a scenario may ask of the bench, each limit with its reason (docs/design.md, "Limits and inputs").

The scenario parsers check the ticks, the plant's sub-steps and the file's size when the file
is loaded; the CLI checks the disk a run's traces need before the run starts. A scenario past
a limit is one line naming the key, the limit and why, never a run that cannot end.
"""

from __future__ import annotations

import math

#: Control periods in one run: an hour of the papers' fastest loop (10 kHz). A lockstep run does
#: 5,000-50,000 periods a second on a 2-core machine, so this is already hours of wall time, and each
#: period writes about 0.5 kB (the trace's row, its spill, the frame log): 17 GB a strategy. 3600 s
#: at 1 us (3.6e9 periods, BenchControl's shortest period) would take weeks and 1.7 TB.
MAX_PERIODS = 36_000_000

#: The plant's RK4 sub-steps in one control period (``[plant.integration] max_substep_s``): one
#: sub-step costs 5-25 us of CPU, so a period stays within about 25 ms. The default 100 us takes 1 at
#: 10 kHz, 10 at 1 kHz and 656 at the longest period BenchControl carries (65.535 ms);
#: ``max_substep_s = 1e-300`` would be 1e297 a period, a run that never ends.
MAX_SUBSTEPS_PER_PERIOD = 1_000

#: The plant's RK4 sub-steps in one run: an hour of a 10 kHz loop at 10 sub-steps a period, or of a
#: 1 kHz loop at 100; 2.5 hours of plant CPU at 25 us each.
MAX_SUBSTEPS_PER_RUN = 360_000_000

#: A scenario file's size. The bundled ones are 1-3 kB; tomllib holds the whole file and its tables in
#: memory, and a profile with a million steps would be walked at every chunk of a run's reference.
MAX_SCENARIO_FILE_BYTES = 1 << 20

#: Disk a trace takes a tick and a value, at most: the CSV's ``%.17g`` (24 characters at the most,
#: ``-2.2250738585072014e-308``) and its separator, plus the 8-byte float64 a run longer than the
#: trace's ring spills while it lasts (harness/record/trace.py).
TRACE_CSV_BYTES_PER_VALUE = 25
TRACE_SPILL_BYTES_PER_VALUE = 8
#: The timing columns the trace spills besides a kind's own (harness.record.trace.TIMING_COLUMNS).
TRACE_TIMING_COLUMNS = 2

#: Disk left free after the traces: the frame logs (about 21 bytes a frame, zlib-compressed BLF), the
#: rerun recording, the reports, and whatever else the machine is doing.
DISK_RESERVE_BYTES = 1 << 30


def trace_disk_bytes(ticks: int, columns: int, strategies: int) -> int:
    """The disk the traces of ``strategies`` runs of ``ticks`` ticks and ``columns`` columns need at
    most: every run's CSV, and one run's spill at a time (each run's is deleted when it ends)."""
    csv = ticks * columns * TRACE_CSV_BYTES_PER_VALUE
    spill = ticks * (columns + TRACE_TIMING_COLUMNS) * TRACE_SPILL_BYTES_PER_VALUE
    return strategies * csv + spill


def substeps_allowed(periods: int, substeps_per_period: float) -> str | None:
    """None if a run of ``periods`` periods of ``substeps_per_period`` plant sub-steps is within the
    limits, else which limit it passes (a float: 1e297 sub-steps must not overflow on the way)."""
    if not math.isfinite(substeps_per_period) or substeps_per_period > MAX_SUBSTEPS_PER_PERIOD:
        return (f"{substeps_per_period:.3g} plant sub-steps a control period, more than the "
                f"{MAX_SUBSTEPS_PER_PERIOD:,} a period may take (harness/limits.py)")
    if periods * substeps_per_period > MAX_SUBSTEPS_PER_RUN:
        return (f"{periods * substeps_per_period:.3g} plant sub-steps in the run, more than the "
                f"{MAX_SUBSTEPS_PER_RUN:,} a run may take (harness/limits.py)")
    return None
