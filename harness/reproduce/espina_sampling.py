"""Espina et al. Section VII (Fig. 18): the experiment overshot more than the simulation, which was
continuous (s domain, not z) and had no sampling delays. Table II's step with the paper's gains (eq (7))
sampled at 0.1-2 ms with 0, 1 and 2 periods of command delay, every strategy; the same loop in its linear
range (no saturation) against the s-domain closed form of eqs (8)-(10); and the 1 kHz scenario with gains
retuned for its delay, whose tracking strategy ranks behind the dead zone, explained by a measurement.

What a delay of d periods is in lockstep (``harness/loop/lockstep.py``): the command answering feedback k
(the state sampled at tick k) is applied over [k + d, k + d + 1). d = 0 applies it over [k, k + 1), the
sampled loop with a zero-order hold and no computation delay (the hold's own half period remains); d = 1 is
what a drive does that applies the newest command at its next tick (Table II's scenario).

=========================  ===============  ======================================================
constant                   value            source
=========================  ===============  ======================================================
PERIODS_S                  0.1 ... 2 ms     issue 15 item 5: from 10 kHz (Table II's
                                            scenario, the second paper's rate) down to 500 Hz
DELAYS                     0, 1, 2          periods of command delay (``command_delay_periods``)
QUICK_GRID                 3 + 3 + 1        ``hil reproduce --quick`` (CI): the ends and 1 kHz at
                                            d = 0 and 1, 1 kHz at d = 2
QUICK_DURATION_S           0.2 s            the slowest settling that still settles (1 ms, d = 1,
                                            about 0.15 s) fits
LINEAR_STEP_RAD_S          5 rad/s          small enough that no command nears the 5 N.m limit
                                            and |v_dq| stays under the converter's 84.9 V in every
                                            stable case (the test checks both on the bench)
LINEAR_TORQUE_LIMIT_NM     5 N.m            out of reach of the 5 rad/s step (its largest
                                            command, 1 ms and d = 1, is 1.5 N.m); iq 18.1 A fits
                                            Feedback's Iq (+-20.47 A)
TRACKING_RATIOS            0.5 ... 1.5      Ki T_t / Kp around 1, where the tracking law's
                                            integrator stops leaving saturation before the
                                            speed reaches its reference
=========================  ===============  ======================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.analysis.tuning import second_order_from_pi, step_overshoot
from harness.reproduce.items import ESPINA, Comparison, Figure, Reproduction, StudyContext

TABLE2 = "espina_table2_no_load"
RETUNED = "espina_table2_1khz"
PERIODS_S = (100e-6, 200e-6, 500e-6, 1e-3, 2e-3)
DELAYS = (0, 1, 2)
#: ``--quick``: the periods run at each delay (every delay keeps its table; d = 2 at 1 ms only, where the
#: linear loop turns unstable)
QUICK_GRID = {0: (100e-6, 1e-3, 2e-3), 1: (100e-6, 1e-3, 2e-3), 2: (1e-3,)}
QUICK_DURATION_S = 0.2
LINEAR_STEP_RAD_S = 5.0
LINEAR_TORQUE_LIMIT_NM = 5.0
TRACKING_RATIOS = (0.5, 0.7, 1.0, 1.25, 1.5)
QUICK_TRACKING_RATIOS = (0.7, 1.25)
#: The four strategies Table II prints, in its order.
PAPER_STRATEGIES = ("dead_zone", "tracking", "tracking_gain", "conditioned")


def sweep_overrides(period_s: float, delay_periods: int, duration_s: float | None = None) -> dict:
    """Table II's scenario sampled at ``period_s`` with ``delay_periods`` of command delay."""
    overrides = {"scenario.control_period_s": period_s, "scenario.command_delay_periods": delay_periods}
    if duration_s is not None:
        overrides["scenario.duration_s"] = duration_s
    return overrides


def linear_overrides(period_s: float, delay_periods: int, duration_s: float | None = None,
                     step_rad_s: float = LINEAR_STEP_RAD_S) -> dict:
    """The same loop in its linear range: a ``step_rad_s`` step with the torque limit (the drive's and
    the controller's e_sat) out of reach, so that the ``none`` strategy is the linear PI of eq (7) behind
    the pre-filter of eq (10). Over-current trips at twice the raised iq limit, as the preset's does."""
    limit_a = LINEAR_TORQUE_LIMIT_NM / (1.5 * 4 * 0.046)   # Table I: Kt = 1.5 P lambda_m
    return {
        **sweep_overrides(period_s, delay_periods, duration_s),
        "reference.steps": [{"time_s": 0.0, "speed_rad_s": step_rad_s}],
        "controller.torque_limit_nm": LINEAR_TORQUE_LIMIT_NM,
        "plant.limits.torque_limit_nm": LINEAR_TORQUE_LIMIT_NM,
        "plant.limits.overcurrent_a": round(2 * limit_a, 1),
    }


def continuous_overshoot_pct(kp: float, ki: float, inertia_kg_m2: float, friction_nm_s: float) -> float:
    """M_p (%) of the s-domain loop: eq (6)'s plant under the PI behind eq (10)'s pre-filter is eq (8),
    wn^2 = Ki/J, 2 zeta wn = (B + Kp)/J (the denominator of eq (9)); M_p = exp(-pi zeta / sqrt(1 - zeta^2))."""
    loop = second_order_from_pi(kp, ki, inertia_kg_m2, friction_nm_s)
    return 0.0 if loop.zeta >= 1 else 100 * step_overshoot(loop)[0]


@dataclass(frozen=True)
class Point:
    """One strategy's run at one period and delay: its scores, and what stopped it if anything did."""

    strategy: str
    period_s: float
    delay_periods: int
    overshoot_rad_s: float
    overshoot_pct: float
    settling_time_s: float
    status: str          # "" (settled), "never settles", "plant fault: ...", "incomplete: ..."
    folder: Path
    torque_limited_s: float = 0.0
    voltage_limited_s: float = 0.0


def _status(result, duration_s: float) -> str:
    if not result.complete:
        return f"incomplete: {result.error}"
    if result.fault is not None:
        at = "" if result.fault.t_s is None else f" at {result.fault.t_s * 1e3:.1f} ms"
        return f"plant fault{at}: {result.fault.message}"
    if not result.scores.settling_time_s.defined:
        return f"never settles within {duration_s * 1e3:.0f} ms"
    return ""


def _points(report, period_s: float, delay: int, duration_s: float) -> list[Point]:
    return [Point(strategy, period_s, delay, float(r.scores.overshoot), float(r.scores.overshoot_pct),
                  float(r.scores.settling_time_s), _status(r, duration_s), report.folder,
                  float(r.scores.torque_limited_time_s), float(r.scores.voltage_limited_time_s))
            for strategy, r in report.results.items()]


def _label(period_s: float) -> str:
    return f"{period_s * 1e6:.0f} us"


def study(context: StudyContext) -> list[Reproduction]:
    from harness.api import load_scenario

    grid = QUICK_GRID if context.quick else {delay: PERIODS_S for delay in DELAYS}
    delays = tuple(grid)
    table2 = load_scenario(TABLE2)
    duration_s = QUICK_DURATION_S if context.quick else table2.duration_s
    bench = context.bench("runs", force=True)
    runs = context.folder("runs")
    sweep, linear = [], []
    for delay in delays:
        for period_s in grid[delay]:
            tag = f"T{period_s * 1e6:.0f}us_d{delay}"
            report = bench.compare(TABLE2, overrides=sweep_overrides(period_s, delay, duration_s),
                                   folder=runs / f"table2_{tag}")
            sweep += _points(report, period_s, delay, duration_s)
            report = bench.compare(TABLE2, ["none"], overrides=linear_overrides(period_s, delay, duration_s),
                                   folder=runs / f"linear_{tag}")
            linear += _points(report, period_s, delay, duration_s)
    found = [_linear_item(context, table2, linear, sweep, delays)]
    unstable = {(p.period_s, p.delay_periods) for p in linear if not _linear(p)}
    found += [_sweep_item(context, table2, sweep, delay, unstable) for delay in delays]
    found.append(_retuned_item(context, bench, runs, table2, sweep, duration_s))
    return found


# -- the linear loop ----------------------------------------------------------------------------------

def _linear_item(context, table2, points: list[Point], sweep: list[Point], delays) -> Reproduction:
    motor = table2.plant.motor
    gains = table2.controller.gains
    s_domain = continuous_overshoot_pct(gains.kp_nm_s_per_rad, gains.ki_nm_per_rad, motor.inertia_kg_m2,
                                        motor.viscous_friction_nm_s)
    comparisons = tuple(Comparison(
        f"linear M_p, {_label(p.period_s)}, d = {p.delay_periods}", "%", p.overshoot_pct, s_domain,
        cause=_linear_cause(p)) for p in points)
    figure = _draw_lines(context.folder("figures") / "linear_overshoot.png",
                         {f"d = {d}": [(p.period_s, p.overshoot_pct, "" if _linear(p) else "unstable") for p in points
                                       if p.delay_periods == d] for d in delays},
                         "M_p (%) of a 5 rad/s step, nothing saturating", s_domain, "s domain, eq (8)")
    stable = [p for p in points if _linear(p)]
    worst = max(stable, key=lambda p: p.overshoot_pct, default=None)
    unstable = [p for p in points if not _linear(p)]
    zeta = second_order_from_pi(gains.kp_nm_s_per_rad, gains.ki_nm_per_rad, motor.inertia_kg_m2,
                                motor.viscous_friction_nm_s).zeta
    notes = (
        f"Eq (7)'s gains behind eq (10)'s pre-filter make the s-domain loop eq (8): with the bench's "
        f"B = {motor.viscous_friction_nm_s:g} N.m.s, zeta = "
        f"{zeta:.3f} "
        f"and M_p = {s_domain:.2f} % (the paper's zeta = 0.707 with its B = 0.05 gives 4.3 %). The bench runs the "
        f"same loop in z: the `none` strategy on a {LINEAR_STEP_RAD_S:g} rad/s step with the torque limit at "
        f"{LINEAR_TORQUE_LIMIT_NM:g} N.m, so that nothing saturates and every difference from eq (8) is the "
        f"sampling, the command delay and the drive's current loop (tests/test_sampling.py checks these runs "
        f"against an exact zero-order-hold model of the loop). "
        + (f"The largest overshoot of a stable loop: {worst.overshoot_pct:.1f} % at {_label(worst.period_s)}, "
           f"d = {worst.delay_periods}. " if worst else "")
        + ("Unstable in z: " + ", ".join(f"{_label(p.period_s)} with d = {p.delay_periods}" for p in unstable)
           + " (the oscillation grows until the torque and voltage limits bound it). " if unstable else "")
        + _section_vii(s_domain, points, sweep, table2.paper_results))
    return Reproduction(ESPINA, "Sec. VII", "the linear speed loop sampled: s domain (eq (8)) against z",
                        comparisons, (Figure(figure, "Linear M_p against the period, one line per delay"),),
                        runs=tuple(dict.fromkeys(p.folder for p in points)), notes=notes)


def _linear(p: Point) -> bool:
    """The run stayed in the linear range: it settled and nothing limited it."""
    return not p.status and p.torque_limited_s == 0 and p.voltage_limited_s == 0


def _linear_cause(p: Point) -> str:
    if _linear(p):
        return "sampling and delay alone (nothing saturates)"
    return (f"unstable in z: {p.status or 'it grows'}; at the torque limit {p.torque_limited_s * 1e3:.0f} ms, "
            f"the voltage limit {p.voltage_limited_s * 1e3:.0f} ms")


def _section_vii(s_domain: float, linear: list[Point], sweep: list[Point], table: dict) -> str:
    """What the runs say of Section VII's claim, from the numbers measured."""
    delay = 1 if any(p.delay_periods == 1 for p in sweep) else min(p.delay_periods for p in sweep)
    fastest = min(p.period_s for p in sweep)
    at = {(p.strategy, p.period_s, p.delay_periods): p for p in sweep}
    lin = {(p.period_s, p.delay_periods): p for p in linear}
    slow = 1e-3 if (PAPER_STRATEGIES[0], 1e-3, delay) in at else max(p.period_s for p in sweep)
    rises = ", ".join(f"{s} {at[s, fastest, delay].overshoot_rad_s:.2f} -> {at[s, slow, delay].overshoot_rad_s:.2f}"
                      for s in PAPER_STRATEGIES if (s, fastest, delay) in at and (s, slow, delay) in at)
    linear_text = ""
    if (fastest, delay) in lin and (slow, delay) in lin and (slow, 0) in lin:
        linear_text = (f"In the linear range M_p is {lin[fastest, delay].overshoot_pct:.1f} % at {_label(fastest)} "
                       f"with d = {delay} against eq (8)'s {s_domain:.1f} %, and at {_label(slow)} "
                       f"{lin[slow, 0].overshoot_pct:.1f} % with d = 0 but {lin[slow, delay].overshoot_pct:.1f} % "
                       f"with d = {delay}: at the same period the delay weighs more than the hold. ")
    both = [s for s in PAPER_STRATEGIES if (s, fastest, delay) in at and (s, slow, delay) in at]
    factors = [at[s, slow, delay].overshoot_rad_s / at[s, fastest, delay].overshoot_rad_s for s in both]
    closest = max((abs(at[s, fastest, delay].overshoot_rad_s - table[s]["overshoot_rad_s"]) for s in both),
                  default=math.nan)
    lower = [p for p in sweep if p.strategy in PAPER_STRATEGIES and p.period_s > fastest
             and (p.strategy, fastest, p.delay_periods) in at
             and p.overshoot_rad_s < at[p.strategy, fastest, p.delay_periods].overshoot_rad_s]
    exceptions = ("Not everywhere: " + ", ".join(
        f"{p.strategy} at {_label(p.period_s)} with d = {p.delay_periods} ({p.overshoot_rad_s:.2f} rad/s)"
        for p in lower) + f" overshoots less than at {_label(fastest)}. ") if lower else ""
    delay_weighs = (slow, delay) in lin and (slow, 0) in lin and \
        lin[slow, delay].overshoot_pct > lin[slow, 0].overshoot_pct
    return (
        "Section VII's claim, on the bench: sampling and a command delay raise the overshoot"
        + (", the delay more than the sampling itself. " if delay_weighs else ". ") + linear_text
        + f"On Table II's step (d = {delay}) the strategies' M_p (rad/s) go from {_label(fastest)} to "
        f"{_label(slow)}: {rises}"
        + (f", {min(factors):.1f} to {max(factors):.1f} times as much" if factors else "")
        + ". " + exceptions + f"At {_label(fastest)} the bench's M_p is within {closest:.2f} rad/s of the paper's continuous "
        "simulation, which is why Table II's scenario runs there. The paper prints neither its experiment's "
        "period and delay nor Fig. 18's numbers, so which period and delay would give Fig. 18 the bench "
        "cannot say: only how much each adds.")


# -- Table II over period and delay --------------------------------------------------------------------

def _sweep_item(context, table2, points: list[Point], delay: int, unstable: set) -> Reproduction:
    paper = table2.paper_results
    mine = [p for p in points if p.delay_periods == delay]
    periods = sorted({p.period_s for p in mine})
    comparisons = []
    for strategy in dict.fromkeys(p.strategy for p in mine):
        for p in (p for p in mine if p.strategy == strategy):
            given = paper.get(strategy, {})
            cause = p.status
            if (p.period_s, delay) in unstable and p.status.startswith("never settles"):
                cause += ": a limit cycle (the linear loop is unstable in z at this period and delay)"
            comparisons.append(Comparison(f"{strategy} M_p, {_label(p.period_s)}", "rad/s", p.overshoot_rad_s,
                                          given.get("overshoot_rad_s"), cause=cause))
            comparisons.append(Comparison(f"{strategy} t_s, {_label(p.period_s)}", "ms", p.settling_time_s * 1e3,
                                          given.get("settling_time_ms"), cause=cause))
    folder = context.folder("figures")
    figure = _draw_sweep(folder / f"table2_d{delay}.png", mine, delay)
    ten_khz = {p.strategy: p for p in mine if p.period_s == min(periods)}
    slowest = {p.strategy: p for p in mine if p.period_s == max(periods)}
    order = lambda found: " < ".join(s for s in sorted(PAPER_STRATEGIES, key=lambda s: found[s].overshoot_rad_s)
                                     if s in found)
    notes = (
        f"Table II's 100 rad/s step with eq (7)'s gains, every strategy, {delay} period"
        f"{'' if delay == 1 else 's'} of command delay; the paper's column is its continuous simulation. "
        f"Ranked by M_p at {_label(min(periods))}: {order(ten_khz)}; at {_label(max(periods))}: "
        f"{order(slowest)} (the paper: conditioned < tracking < dead_zone < tracking_gain). "
        "A run that never settles has an undefined t_s; a run whose plant tripped would say so beside its "
        + ("numbers (one did)." if any(p.status.startswith("plant fault") for p in mine) else
           f"numbers (none did: no run reached the {table2.plant.limits.overspeed_rad_s:g} rad/s overspeed trip "
           f"or the {table2.plant.limits.overcurrent_a:g} A over-current trip).")
        + (" The runs without an anti-windup (none) wind up and never settle within the run; every strategy "
           "with one settles wherever the linear loop is stable." if all(
               math.isfinite(p.settling_time_s) for p in mine if p.strategy != "none"
               and (p.period_s, delay) not in unstable) else ""))
    span = _label(periods[0]) if len(periods) == 1 else f"{_label(periods[0])} to {max(periods) * 1e3:g} ms"
    return Reproduction(ESPINA, "Table II", f"sampled at {span}, d = {delay}", tuple(comparisons),
                        (Figure(figure, f"M_p and t_s against the period, d = {delay}, one line per strategy"),),
                        runs=tuple(dict.fromkeys(p.folder for p in mine)), notes=notes)


# -- the 1 kHz retuned scenario --------------------------------------------------------------------------

def saturation_exit(trace) -> tuple[float, float]:
    """(t_s, speed - reference in rad/s) at the last tick of the run's first saturated stretch (the
    controller's own ``saturated`` telemetry); NaNs if it never saturates."""
    saturated = np.asarray(trace["saturated"]) == 1
    first = np.flatnonzero(saturated)
    if first.size == 0:
        return math.nan, math.nan
    unsaturated_after = np.flatnonzero(~saturated[first[0]:])
    last = first[0] + (unsaturated_after[0] - 1 if unsaturated_after.size else saturated.size - 1 - first[0])
    return float(trace["t_s"][last]), float(trace["speed_rad_s"][last] - trace["speed_ref_rad_s"][last])


def predicted_exit_rad_s(scenario, strategy: str) -> float:
    """Speed - reference when the tracking law (eq (13); eq (14): T_t / G) leaves saturation, in closed form.

    At the torque limit the speed ramps at a = e_sat / J and the error falls at that rate; the tracking
    integrator, dI/dt = Ki e - (Kp e + I - e_sat) / T_t, then follows the ramp's steady solution
    I - e_sat = (Ki T_t - Kp)(e + a T_t), and u = Kp e + I comes back to e_sat where e = a (T_t - Kp/Ki)
    below zero: ahead of the reference when T_t < Kp/Ki, past it when T_t > Kp/Ki. (The steady solution
    needs the rise, about 50 ms, to be long against T_t; at 1 kHz the exit is seen to a sample, 2 rad/s.)
    """
    settings = scenario.controller
    gains = settings.gains
    time_constant_s = settings.tracking_time_constant_s / (settings.tracking_gain if strategy == "tracking_gain"
                                                           else 1.0)
    slope = settings.torque_limit_nm / scenario.plant.motor.inertia_kg_m2
    return slope * (time_constant_s - gains.kp_nm_s_per_rad / gains.ki_nm_per_rad)


def tracking_ratio(scenario) -> float:
    """Ki T_t / Kp = T_t / (Kp/Ki): the tracking time constant against the PI's own time constant."""
    gains = scenario.controller.gains
    return gains.ki_nm_per_rad * scenario.controller.tracking_time_constant_s / gains.kp_nm_s_per_rad


def _ranking(overshoots: dict[str, float]) -> str:
    return " < ".join(sorted((s for s in PAPER_STRATEGIES if s in overshoots), key=lambda s: overshoots[s]))


def _retuned_item(context, bench, runs: Path, table2, sweep: list[Point], duration_s: float) -> Reproduction:
    from harness.api import load_scenario

    quick = context.quick
    duration = {"scenario.duration_s": duration_s}
    retuned = load_scenario(RETUNED, duration)
    ratio_10khz = tracking_ratio(table2)
    gains = retuned.controller.gains
    rescaled_s = ratio_10khz * gains.kp_nm_s_per_rad / gains.ki_nm_per_rad
    rescaled = load_scenario(RETUNED, {**duration, "controller.tracking_time_constant_s": rescaled_s})
    as_is = bench.compare(retuned, folder=runs / "retuned_1khz")
    kept = bench.compare(rescaled, ("tracking", "tracking_gain"), folder=runs / "retuned_1khz_tt_rescaled")
    paper_gains = {p.strategy: p for p in sweep if p.period_s == retuned.control_period_s
                   and p.delay_periods == retuned.command_delay_periods}
    ten_khz = {p.strategy: p for p in sweep if p.period_s == table2.control_period_s
               and p.delay_periods == table2.command_delay_periods}
    table = table2.paper_results
    comparisons = []
    for strategy in PAPER_STRATEGIES:
        paper = table.get(strategy, {})
        variants = [(f"T_t = {retuned.controller.tracking_time_constant_s * 1e3:.2f} ms", as_is, retuned)]
        if strategy.startswith("tracking"):  # the others do not read T_t
            variants.append((f"T_t = {rescaled_s * 1e3:.2f} ms", kept, rescaled))
        for label, report, scenario in variants:
            result = report.results[strategy]
            t_exit, excess = saturation_exit(result.trace)
            cause = f"leaves saturation at {t_exit * 1e3:.0f} ms, {excess:+.1f} rad/s from the reference"
            if strategy.startswith("tracking"):
                cause += f" (closed form a (T_t - Kp/Ki): {predicted_exit_rad_s(scenario, strategy):+.1f})"
            comparisons.append(Comparison(f"{strategy} M_p, 1 kHz retuned, {label}", "rad/s",
                                          float(result.scores.overshoot), paper.get("overshoot_rad_s"),
                                          cause=cause))
            comparisons.append(Comparison(f"{strategy} t_s, 1 kHz retuned, {label}", "ms",
                                          float(result.scores.settling_time_s) * 1e3, paper.get("settling_time_ms"),
                                          cause=_status(result, duration_s)))
        if strategy in paper_gains:
            p = paper_gains[strategy]
            comparisons.append(Comparison(f"{strategy} M_p, 1 kHz, eq (7)'s gains", "rad/s", p.overshoot_rad_s,
                                          paper.get("overshoot_rad_s"), cause=p.status))
    # tracking's M_p against Ki T_t / Kp, at 10 kHz with eq (7)'s gains and at 1 kHz retuned
    curves = {}
    for name, scenario in (("10 kHz, eq (7)'s gains", table2), ("1 kHz, retuned", retuned)):
        g = scenario.controller.gains
        points = []
        for ratio in QUICK_TRACKING_RATIOS if quick else TRACKING_RATIOS:
            tt_s = ratio * g.kp_nm_s_per_rad / g.ki_nm_per_rad
            report = bench.compare(scenario, ["tracking"], folder=runs / f"tracking_{scenario.name}_r{ratio:g}",
                                   overrides={**duration, "controller.tracking_time_constant_s": tt_s})
            overshoot = float(report.results["tracking"].scores.overshoot)
            points.append((ratio, overshoot))
            comparisons.append(Comparison(f"tracking M_p, {name}, Ki T_t / Kp = {ratio:g} (T_t = {tt_s * 1e3:.2f} ms)",
                                          "rad/s", overshoot))
        curves[name] = points
    levels = {"10 kHz, eq (7)'s gains": {s: ten_khz[s].overshoot_rad_s for s in ("dead_zone", "conditioned")
                                         if s in ten_khz},
              "1 kHz, retuned": {s: float(as_is.results[s].scores.overshoot) for s in ("dead_zone", "conditioned")}}
    figure = _draw_tracking(context.folder("figures") / "tracking_ratio.png", curves, levels,
                            {"10 kHz, eq (7)'s gains": ratio_10khz, "1 kHz, retuned": tracking_ratio(retuned)})
    crossings = {name: _crossing(points, levels[name].get("dead_zone", math.nan)) for name, points in curves.items()}
    mp = lambda report: {s: float(r.scores.overshoot) for s, r in report.results.items()}
    rankings = [("Table II (the paper, continuous)", {s: table[s]["overshoot_rad_s"] for s in PAPER_STRATEGIES}),
                ("10 kHz, eq (7)'s gains", {s: p.overshoot_rad_s for s, p in ten_khz.items()}),
                ("1 kHz, eq (7)'s gains", {s: p.overshoot_rad_s for s, p in paper_gains.items()}),
                (f"1 kHz retuned (the scenario, T_t = Kt/Ki = {retuned.controller.tracking_time_constant_s * 1e3:.2f} ms)",
                 mp(as_is)),
                (f"1 kHz retuned, T_t = {ratio_10khz:.2f} Kp/Ki = {rescaled_s * 1e3:.2f} ms", {**mp(as_is), **mp(kept)})]
    g10 = table2.controller.gains
    notes = (
        "Ranked by M_p: " + "; ".join(f"{name}: {_ranking(values)}" for name, values in rankings if values) + ". "
        f"Why: the dead zone holds its integrator at e_sat and leaves saturation as the speed reaches the "
        f"reference; conditioned integration leaves it e_sat/Kp before; the tracking law leaves it a (Kp/Ki - T_t) "
        f"before (a = e_sat/J, see the closed form beside each exit), so tracking beats the dead zone while "
        f"T_t < Kp/Ki. The scenario's T_t = Kt/Ki keeps Ki T_t = Kt = "
        f"{gains.ki_nm_per_rad * retuned.controller.tracking_time_constant_s:.3f} N.m/A from the 10 kHz reading "
        f"of eq (13), but Kp fell from {g10.kp_nm_s_per_rad:g} to {gains.kp_nm_s_per_rad:g}: Ki T_t / Kp went "
        f"from {ratio_10khz:.2f} to {tracking_ratio(retuned):.2f}, past 1, and the tracking integrator leaves "
        f"saturation after the speed has passed the reference. Keeping Ki T_t / Kp = {ratio_10khz:.2f} "
        f"(T_t = {rescaled_s * 1e3:.2f} ms) gives the ranking of the last line. Measured over T_t (the figure): "
        "tracking's M_p meets the dead zone's at Ki T_t / Kp = "
        + " and ".join(f"{value:.2f} ({name})" for name, value in crossings.items()) + ", where the closed form "
        "puts the two exits together (1). Tracking with gain (T_t / G) is past 1 in both scenarios, which is "
        "why it ranks last at 10 kHz as in the paper.")
    return Reproduction(ESPINA, "Table II", "at 1 kHz with gains retuned for the delay (espina_table2_1khz)",
                        tuple(comparisons), (Figure(figure, "Tracking's M_p against Ki T_t / Kp, with the dead "
                                                            "zone's and conditioned's M_p"),),
                        runs=(as_is.folder, kept.folder), notes=notes)


def _crossing(points: list[tuple[float, float]], level: float) -> float:
    """The ratio at which the (ratio, M_p) curve meets ``level``, linearly between the points that bracket
    it; NaN if none do."""
    for (r0, m0), (r1, m1) in zip(points, points[1:]):
        if (m0 - level) * (m1 - level) <= 0 and m1 != m0:
            return r0 + (level - m0) * (r1 - r0) / (m1 - m0)
    return math.nan


# -- figures -------------------------------------------------------------------------------------------

def _draw_tracking(path: Path, curves: dict[str, list[tuple[float, float]]], levels: dict[str, dict[str, float]],
                   scenario_ratios: dict[str, float]) -> Path:
    from harness.plotting import new_figure, png_bytes

    figure, (ax,) = new_figure(1, height_in=3.8)
    styles = {"dead_zone": ":", "conditioned": "--"}
    for i, (name, points) in enumerate(curves.items()):
        colour = f"C{i}"
        ax.plot([p[0] for p in points], [p[1] for p in points], marker="o", color=colour, label=f"tracking, {name}")
        for strategy, value in levels.get(name, {}).items():
            ax.axhline(value, color=colour, linestyle=styles[strategy], linewidth=1, label=f"{strategy}, {name}")
        ax.axvline(scenario_ratios[name], color=colour, alpha=0.4, linewidth=6)
    ax.axvline(1.0, color="grey", linewidth=1)
    ax.set_xlabel("Ki T_t / Kp (the wide bars: each scenario's own)")
    ax.set_ylabel("M_p (rad/s)")
    ax.legend(fontsize=7)
    path.write_bytes(png_bytes(figure))
    return path


def _draw_lines(path: Path, lines: dict[str, list[tuple[float, float, str]]], ylabel: str,
                level: float | None = None, level_label: str = "") -> Path:
    from harness.plotting import png_bytes, new_figure

    figure, (ax,) = new_figure(1, height_in=3.6)
    for label, values in lines.items():
        x = np.array([v[0] * 1e3 for v in values])
        y = np.array([v[1] if not v[2] else np.nan for v in values])
        (line,) = ax.plot(x, y, marker="o", label=label)
        for period_s, _, status in values:
            if status:
                ax.plot(period_s * 1e3, 0.95, marker="x", markersize=10, color=line.get_color(),
                        transform=ax.get_xaxis_transform(), clip_on=False)
    low, high = ax.get_ylim()
    ax.set_ylim(low, high + 0.25 * (high - low))  # room above the lines for the marks of the unstable runs
    ax.set_title("x at the top: unstable in z (the oscillation grows until the limits bound it)", fontsize=9)
    if level is not None:
        ax.axhline(level, color="grey", linestyle="--", label=level_label)
    _period_axis(ax, sorted({v[0] for values in lines.values() for v in values}))
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    path.write_bytes(png_bytes(figure))
    return path


def _period_axis(ax, periods_s) -> None:
    ax.set_xscale("log")
    ax.set_xticks([p * 1e3 for p in periods_s], [f"{p * 1e3:g}" for p in periods_s])
    ax.minorticks_off()
    ax.set_xlabel("control period (ms)")


def _draw_sweep(path: Path, points: list[Point], delay: int) -> Path:
    from harness.plotting import colours, new_figure, png_bytes

    strategies = list(dict.fromkeys(p.strategy for p in points))
    palette = colours(strategies)
    figure, (mp_ax, ts_ax) = new_figure(2, height_in=3.2)
    for strategy in strategies:
        mine = sorted((p for p in points if p.strategy == strategy), key=lambda p: p.period_s)
        x = np.array([p.period_s * 1e3 for p in mine])
        mp_ax.plot(x, [max(p.overshoot_rad_s, 1e-2) for p in mine], marker="o", color=palette[strategy],
                   label=strategy)
        ts = np.array([p.settling_time_s * 1e3 for p in mine])
        ts_ax.plot(x, ts, marker="o", color=palette[strategy], label=strategy)
        for p in mine:
            if p.status.startswith("plant fault") or p.status.startswith("incomplete"):
                mp_ax.plot(p.period_s * 1e3, max(p.overshoot_rad_s, 1e-2), marker="X", markersize=10,
                           color=palette[strategy])
            if not math.isfinite(p.settling_time_s):
                ts_ax.plot(p.period_s * 1e3, 1.0, marker="^", markersize=8, color=palette[strategy],
                           transform=ts_ax.get_xaxis_transform(), clip_on=False)
    _period_axis(mp_ax, sorted({p.period_s for p in points}))
    _period_axis(ts_ax, sorted({p.period_s for p in points}))
    mp_ax.set_yscale("log")
    mp_ax.set_ylabel("M_p (rad/s)")
    mp_ax.set_title(f"Table II's step, eq (7)'s gains, d = {delay} (X: plant fault; clamp lies under dead_zone)",
                    fontsize=9)
    ts_ax.set_ylabel("t_s 0.5 % (ms); ^ never settles")
    mp_ax.legend(fontsize=7, ncol=3)
    path.write_bytes(png_bytes(figure))
    return path
