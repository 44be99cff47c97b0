"""Espina et al.'s unprinted parameters fitted to Tables II and III by lockstep runs of the bench, beside the
readings the bundled scenarios chose; and eq (9)'s damping with Table I's friction and with the bench's.

The parameters the paper does not print (docs/decisions.md): the drive's torque limit (e_sat of eqs (11)-(14),
fitted to the four strategies' t_r of Table II, of Table III and of both), the tracking time constant T_t of
eq (13), eq (14)'s gain G on the fitted T_t, and the dead zone's limit and gain of eq (11). Each strategy's
parameters are fitted to both tables at once (one controller runs both) on the scenarios' torque limit.

The objective is :func:`harness.analysis.fitting.relative_least_squares` of the paper's numbers: the sum of
((ours - paper) / paper)^2 over the fitted strategies' t_r, t_p, M_p and t_s(0.5 %) (the torque limit: t_r
only). Each number weighs by its own size, so M_p (0.4-4 rad/s, the bench's differences 10-60 %) outweighs
the times (50-90 ms, differences of 1-6 %): in effect M_p first.

``context.quick`` runs the bench at the stored :data:`FITTED` values and at the chosen ones only (their
residuals, no search); the full version searches (golden-section search on a bracket, Nelder-Mead for the
dead zone's two parameters) and reports what it finds beside the stored values.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from harness.analysis.fitting import Minimum, golden_section, nelder_mead, relative_least_squares
from harness.analysis.tuning import second_order_from_pi, step_overshoot
from harness.reproduce.items import ESPINA, Comparison, Figure, Reproduction, StudyContext

TABLE2, TABLE3 = "espina_table2_no_load", "espina_table3_full_load"
TABLE_NAMES = {TABLE2: "Table II", TABLE3: "Table III"}
#: Each table's run is cut once every strategy has settled (final_value = "target": the scores do not depend
#: on the run's length after that): Table II's slowest t_s is 59 ms, Table III's 92 ms on the bench; a
#: reading that settles later than this is scored undefined, which the search takes as the worst.
DURATION_S = {TABLE2: 0.08, TABLE3: 0.11}
PAPER_STRATEGIES = ("dead_zone", "tracking", "tracking_gain", "conditioned")
#: Tables II and III's rows: (the scenario's paper key, the paper's symbol, its unit, the bench's score,
#: the score's scale to that unit).
METRICS = (
    ("rise_time_ms", "t_r", "ms", "rise_time_s", 1e3),
    ("peak_time_ms", "t_p", "ms", "peak_time_s", 1e3),
    ("overshoot_rad_s", "M_p", "rad/s", "overshoot", 1.0),
    ("settling_time_ms", "t_s", "ms", "settling_time_s", 1e3),
)
#: Table I's friction, the one the speed PI of eq (7) was tuned with (docs/decisions.md).
TABLE1_FRICTION_NM_S = 0.05


@dataclass(frozen=True)
class Readings:
    """One value of every unprinted parameter.

    | field | unit | what |
    |---|---|---|
    | torque_limit_table2_nm | N.m | the drive's torque limit for Table II (the controller's e_sat, the plant's) |
    | torque_limit_table3_nm | N.m | the same for Table III |
    | torque_limit_both_nm | N.m | one torque limit for both tables |
    | tracking_time_constant_s | s | T_t of eq (13) (tracking, and tracking with gain's base) |
    | tracking_gain | 1 | G of eq (14), on ``tracking_time_constant_s`` (time constant T_t / G) |
    | tracking_gain_kt_over_ki | 1 | G of eq (14) on the earlier reading of T_t, Kt/Ki = 2.244 ms |
    | dead_zone_limit_nm | N.m | the dead zone's limit of eq (11) (strategies.DeadZone) |
    | dead_zone_gain | rad/(s N.m) | the dead zone's feedback gain of eq (11) (strategies.DeadZone) |
    """

    torque_limit_table2_nm: float
    torque_limit_table3_nm: float
    torque_limit_both_nm: float
    tracking_time_constant_s: float
    tracking_gain: float
    tracking_gain_kt_over_ki: float
    dead_zone_limit_nm: float
    dead_zone_gain: float


#: What the full search found, to 4 significant digits: ``PYTHONPATH=. .venv/bin/hil reproduce --out
#: /tmp/fits-out/full2 --study espina_fits`` on 2026-12-23 (495 s of wall time on the shared 2-core machine,
#: 450 runs), with the bundled scenarios already holding :data:`SCENARIO_HOLDS`' readings (the torque limit's
#: fits run the four strategies as the scenarios set them). The search's own minima, unrounded: 1.6099,
#: 1.6534 and 1.6420 N.m; 1.7893 ms; 0.44854 and 0.56284; 1.9522 N.m and 351.46 rad/(s N.m) (a first
#: search on the readings chosen before gave the same to 4 digits). :data:`FITTED_OBJECTIVES` holds the
#: objective at these rounded values (``--quick``).
FITTED = Readings(
    torque_limit_table2_nm=1.610,
    torque_limit_table3_nm=1.653,
    torque_limit_both_nm=1.642,
    tracking_time_constant_s=1.789e-3,
    tracking_gain=0.4485,
    tracking_gain_kt_over_ki=0.5628,
    dead_zone_limit_nm=1.952,
    dead_zone_gain=351.5,
)
#: The readings chosen before the fit (docs/decisions.md), each with its source:
#:
#: | field | value | source |
#: |---|---|---|
#: | torque limits | 1.6 N.m | 2.5 x Table I's rated 0.64 N.m: Table II's t_r with friction negligible, Fig. 5 |
#: | tracking_time_constant_s | 2.244 ms | Kt/Ki: eq (13)'s unit feedback, the saturation in amperes (Fig. 1's iq*) |
#: | tracking_gain, tracking_gain_kt_over_ki | 0.5 | a choice (the paper does not print G) |
#: | dead_zone_limit_nm | 1.6 N.m | the output limit (strategies.DeadZone's default) |
#: | dead_zone_gain | 123 rad/(s N.m) | Ki: eq (11)'s ``K_i e_int`` read literally (strategies.DeadZone's default) |
CHOSEN = Readings(
    torque_limit_table2_nm=1.6,
    torque_limit_table3_nm=1.6,
    torque_limit_both_nm=1.6,
    tracking_time_constant_s=2.244e-3,
    tracking_gain=0.5,
    tracking_gain_kt_over_ki=0.5,
    dead_zone_limit_nm=1.6,
    dead_zone_gain=123.0,
)
#: Which of the two readings the bundled Table II/III scenarios hold, by field (tests/test_fits.py checks it).
SCENARIO_HOLDS = {
    "torque_limit_table2_nm": "chosen",
    "torque_limit_table3_nm": "chosen",
    "tracking_time_constant_s": "fitted",
    "tracking_gain": "fitted",
    "dead_zone_limit_nm": "fitted",
    "dead_zone_gain": "chosen",
}
#: The objective at :data:`FITTED`, by fit (the same search; tests/test_fits.py runs the bench again there).
FITTED_OBJECTIVES = {
    "torque_limit_table2": 1.52694e-05,
    "torque_limit_table3": 0.000426229,
    "torque_limit_both": 0.00237676,
    "tracking_time_constant": 0.015253,
    "tracking_gain": 0.0111023,
    "tracking_gain_kt_over_ki": 0.0111022,
    "dead_zone": 0.0122604,
}


def _torque_limit(field_name: str) -> Callable[[Readings], dict]:
    def overrides(r: Readings) -> dict:
        value = getattr(r, field_name)
        return {"controller.torque_limit_nm": value, "plant.limits.torque_limit_nm": value}
    return overrides


@dataclass(frozen=True)
class Fit:
    """One fit: the parameters (fields of :class:`Readings`) it moves, the strategies and tables whose
    numbers it fits, the metrics (the paper's keys), the scenario overrides of a reading, and the search:
    golden-section on [low, high] (log10 of the value when ``log``) for one parameter, Nelder-Mead on the
    log10 of two from the chosen reading with ``steps``."""

    name: str
    item: str
    title: str
    parameters: tuple[str, ...]
    units: tuple[tuple[str, float], ...]   # (display unit, scale) of each parameter
    strategies: tuple[str, ...]
    tables: tuple[str, ...]
    metrics: tuple[str, ...]
    overrides: Callable[[Readings], dict]
    bracket: tuple[float, float] = (0.0, 1.0)
    log: bool = False
    tolerance: float = 1e-3
    steps: tuple[float, ...] = ()


ALL_METRICS = tuple(m[0] for m in METRICS)
FITS = (
    Fit("torque_limit_table2", "Table II: e_sat", "the torque limit fitted to Table II's rise times",
        ("torque_limit_table2_nm",), (("N.m", 1.0),), PAPER_STRATEGIES, (TABLE2,), ("rise_time_ms",),
        _torque_limit("torque_limit_table2_nm"), bracket=(1.55, 1.72), tolerance=1e-3),
    Fit("torque_limit_table3", "Table III: e_sat", "the torque limit fitted to Table III's rise times",
        ("torque_limit_table3_nm",), (("N.m", 1.0),), PAPER_STRATEGIES, (TABLE3,), ("rise_time_ms",),
        _torque_limit("torque_limit_table3_nm"), bracket=(1.55, 1.72), tolerance=1e-3),
    Fit("torque_limit_both", "Tables II and III: e_sat", "one torque limit fitted to both tables' rise times",
        ("torque_limit_both_nm",), (("N.m", 1.0),), PAPER_STRATEGIES, (TABLE2, TABLE3), ("rise_time_ms",),
        _torque_limit("torque_limit_both_nm"), bracket=(1.55, 1.72), tolerance=1e-3),
    Fit("tracking_time_constant", "eq (13): T_t", "the tracking time constant fitted to both tables",
        ("tracking_time_constant_s",), (("ms", 1e3),), ("tracking",), (TABLE2, TABLE3), ALL_METRICS,
        lambda r: {"controller.tracking_time_constant_s": r.tracking_time_constant_s},
        bracket=(math.log10(0.5e-3), math.log10(8.1e-3)), log=True, tolerance=0.004),
    Fit("tracking_gain", "eq (14): G", "eq (14)'s G on the fitted T_t, fitted to both tables",
        ("tracking_gain",), (("1", 1.0),), ("tracking_gain",), (TABLE2, TABLE3), ALL_METRICS,
        lambda r: {"controller.tracking_time_constant_s": r.tracking_time_constant_s,
                          "controller.tracking_gain": r.tracking_gain},
        bracket=(0.05, 1.0), tolerance=0.004),
    Fit("tracking_gain_kt_over_ki", "eq (14): G on T_t = Kt/Ki",
        "eq (14)'s G on the earlier reading T_t = Kt/Ki, fitted to both tables",
        ("tracking_gain_kt_over_ki",), (("1", 1.0),), ("tracking_gain",), (TABLE2, TABLE3), ALL_METRICS,
        lambda r: {"controller.tracking_time_constant_s": CHOSEN.tracking_time_constant_s,
                          "controller.tracking_gain": r.tracking_gain_kt_over_ki},
        bracket=(0.05, 1.0), tolerance=0.004),
    Fit("dead_zone", "eq (11): the dead zone", "the dead zone's limit and gain fitted to both tables",
        ("dead_zone_limit_nm", "dead_zone_gain"), (("N.m", 1.0), ("rad/(s N.m)", 1.0)), ("dead_zone",),
        (TABLE2, TABLE3), ALL_METRICS,
        lambda r: {"controller.dead_zone_limit_nm": r.dead_zone_limit_nm,
                          "controller.dead_zone_gain": r.dead_zone_gain},
        log=True, tolerance=0.005, steps=(0.05, 0.5)),
)


class Runner:
    """Lockstep runs of the bench, each (scenario, strategy, overrides) once: the search's into one
    folder a strategy, overwritten; the reported ones each into its own, kept."""

    def __init__(self, context: StudyContext) -> None:
        self.search_bench = context.bench("search", force=True)
        self.kept_bench = context.bench("runs", force=True)
        self.kept: dict[tuple, tuple[dict[str, float], Path]] = {}
        self.runs = 0

    def scores(self, table: str, strategy: str, overrides: Mapping[str, float], *,
               keep: bool = False) -> dict[str, float]:
        """The paper's metrics (its keys and units) of one run."""
        from harness.api import load_scenario

        key = (table, strategy, tuple(sorted(overrides.items())))
        if keep and key in self.kept:
            return self.kept[key][0]
        scenario = load_scenario(table, {"scenario.duration_s": DURATION_S[table], **overrides})
        bench = self.kept_bench if keep else self.search_bench
        label = f"{TABLE_NAMES[table].replace(' ', '')}-{strategy}"
        folder = bench.out / (f"{label}-{len(self.kept):03d}" if keep else label)
        result = bench.run(scenario, strategy, folder=folder)
        self.runs += 1
        found = {paper_key: float(result.scores[key_]) * scale for paper_key, _, _, key_, scale in METRICS}
        if keep:
            self.kept[key] = (found, folder)
        return found


def _paper(table: str, strategy: str) -> dict[str, float]:
    from harness.api import load_scenario

    return dict(load_scenario(table).paper_results.get(strategy, {}))


def residuals(runner: Runner, fit: Fit, readings: Readings, *, keep: bool = False,
              folders: list[Path] | None = None) -> list[tuple]:
    """(table, strategy, metric, ours, paper) for each number the fit fits (the kept runs' folders appended
    to ``folders``)."""
    found = []
    for table in fit.tables:
        for strategy in fit.strategies:
            overrides = fit.overrides(readings)
            ours = runner.scores(table, strategy, overrides, keep=keep)
            if folders is not None and keep:
                folders.append(runner.kept[(table, strategy, tuple(sorted(overrides.items())))][1])
            paper = _paper(table, strategy)
            found += [(table, strategy, metric, ours[metric], paper[metric]) for metric in fit.metrics]
    return found


def objective(rows: list[tuple]) -> float:
    return relative_least_squares([r[3] for r in rows], [r[4] for r in rows])


def search(runner: Runner, fit: Fit, start: Readings) -> tuple[Readings, Minimum]:
    """The fit's minimum, from ``start`` (the other parameters as ``start`` holds them)."""
    def at(values) -> Readings:
        values = [10.0 ** v if fit.log else v for v in np.atleast_1d(values)]
        return replace(start, **dict(zip(fit.parameters, (float(v) for v in values))))

    def evaluate(values) -> float:
        return objective(residuals(runner, fit, at(values)))

    if len(fit.parameters) == 1:
        low, high = fit.bracket
        best = golden_section(evaluate, low, high, tolerance=fit.tolerance)
    else:
        first = [math.log10(getattr(start, p)) for p in fit.parameters]
        best = nelder_mead(evaluate, first, fit.steps, tolerance=fit.tolerance, max_evaluations=60)
    return at(best.x), best


def study(context: StudyContext) -> list[Reproduction]:
    runner = Runner(context)
    fitted = FITTED
    searched: dict[str, Minimum] = {}
    if not context.quick:
        for fit in FITS:  # in order: G's fit runs on the T_t just fitted
            start = replace(fitted, **{name: getattr(CHOSEN, name) for name in fit.parameters})
            fitted, searched[fit.name] = search(runner, fit, start)
    found = [_fit_reproduction(context, runner, fit, fitted, CHOSEN, searched.get(fit.name)) for fit in FITS]
    found.append(_damping_reproduction(context))
    return found


def _value_text(fit: Fit, readings: Readings) -> str:
    return ", ".join(f"{name} = {getattr(readings, name) * scale:.4g} {unit}"
                     for name, (unit, scale) in zip(fit.parameters, fit.units))


def _fit_reproduction(context: StudyContext, runner: Runner, fit: Fit, fitted: Readings, chosen: Readings,
                      searched: Minimum | None) -> Reproduction:
    folders: list[Path] = []
    rows = {label: residuals(runner, fit, readings, keep=True, folders=folders)
            for label, readings in (("fitted", fitted), ("chosen", chosen))}
    values = {label: objective(r) for label, r in rows.items()}
    comparisons = []
    for name, (unit, scale) in zip(fit.parameters, fit.units):
        comparisons += [Comparison(f"{name} {label}", unit, getattr(readings, name) * scale)
                        for label, readings in (("fitted", fitted), ("chosen", chosen))]
    comparisons += [Comparison(f"objective {label}", "1", value) for label, value in values.items()]
    units = {m[0]: (m[1], m[2]) for m in METRICS}
    for label, found in rows.items():
        for table, strategy, metric, ours, paper in found:
            symbol, unit = units[metric]
            slow = table == TABLE3 and metric != "overshoot_rad_s" and not fit.name.startswith("torque_limit")
            comparisons.append(Comparison(f"{label}: {TABLE_NAMES[table]} {strategy} {symbol}", unit, ours, paper,
                                          cause=TABLE3_SLOW if slow else ""))
    notes = (f"Objective: sum of ((ours - paper) / paper)^2 over {', '.join(units[m][0] for m in fit.metrics)} "
             f"of {', '.join(fit.strategies)} in {' and '.join(TABLE_NAMES[t] for t in fit.tables)}. "
             f"Fitted: {_value_text(fit, fitted)} (objective {values['fitted']:.4g}); "
             f"chosen: {_value_text(fit, chosen)} (objective {values['chosen']:.4g}). ")
    if searched is not None:
        stored = FITTED_OBJECTIVES.get(fit.name, math.nan)
        notes += (f"This run's search: {searched.evaluations} evaluations, objective {searched.value:.6g} "
                  f"(stored: {stored:.6g}). ")
    notes += CONSEQUENCES.get(fit.name, "")
    figure = _residual_figure(context, fit, rows)
    return Reproduction(ESPINA, fit.item, fit.title, tuple(comparisons), figures=(figure,),
                        runs=tuple(dict.fromkeys(folders)),
                        notes=notes)


#: The measured cause of Table III's long times at the scenarios' torque limit (the torque-limit fits).
TABLE3_SLOW = ("the torque limit, 1.6 N.m (Table II's), is below the 1.653 N.m Table III's rise times give: "
               "every strategy's t_r is 3.7-6.3 % long")

#: What the bundled scenarios keep and why, by fit (measured by the full search; docs/decisions.md).
CONSEQUENCES = {
    "torque_limit_table2": (
        "Kept: 1.6 N.m. The fit moves t_r by 0.3-0.4 ms (3-4 control periods, under 1 %), and one drive runs "
        "both tables: Table III alone wants 1.653 N.m."),
    "torque_limit_table3": (
        "Kept: 1.6 N.m, the limit Table II's rise times give (1.610), so Table III runs 3.7-6.3 % slow (t_r "
        "84.3 against 79.3 ms): its rise times need 1.653 N.m with the constant 0.64 N.m load, 0.043 N.m more "
        "than Table II's. No one limit fits both tables (below)."),
    "torque_limit_both": (
        "Kept: 1.6 N.m (above). One limit for both tables, 1.642 N.m, leaves Table III up to 1.8 % slow and "
        "makes Table II 1.7-2.1 % fast. Fig. 17's load impact, 2.5 x 0.64 = 1.6 N.m, equals the kept limit: "
        "the drive then has no torque left to accelerate and no strategy can reject it; a Fig. 17 scenario "
        "needs a limit above 1.6 N.m, 1.642 N.m as this fit gives."),
    "tracking_time_constant": (
        "The scenarios now hold the fitted 1.789 ms (0.80 Kt/Ki): Table II's M_p 1.26 against 1.2 rad/s where "
        "Kt/Ki gave 1.65, Table III's 0.76 against 0.8 where it gave 0.99."),
    "tracking_gain": (
        "The scenarios now hold the fitted G = 0.4485 on the fitted T_t (chosen before: 0.5, which overshot "
        "4.91 and 2.94 rad/s against 4.0 and 2.5). What the fit sets is T_t / G = 3.99 ms."),
    "tracking_gain_kt_over_ki": (
        "On the earlier T_t = Kt/Ki the fit gives G = 0.5628: T_t / G = 3.99 ms again, the same time constant "
        "as on the fitted T_t, so G and T_t are not separately identified by eq (14)'s strategy alone."),
    "dead_zone": (
        "The scenarios now hold the fitted limit, 1.952 N.m: the chosen one, the torque limit, made the dead "
        "zone the clamp (M_p within 0.003 rad/s of it; 2.86 and 1.71 rad/s against the paper's 3.4 and 2.4). "
        "The gain keeps its default Ki = 123: the fitted 351.5 moves M_p by 0.002 rad/s (a gain from 100 to "
        "1e4 gives the same M_p within 0.004 rad/s), the gain is not identified."),
}


def _residual_figure(context: StudyContext, fit: Fit, rows: Mapping[str, list[tuple]]) -> Figure:
    from harness.plotting import new_figure, png_bytes

    units = {m[0]: (m[1], m[2]) for m in METRICS}
    figure, axes = new_figure(rows=len(fit.metrics), height_in=2.4, sharex=False)
    for ax, metric in zip(axes, fit.metrics):
        labels = [f"{TABLE_NAMES[t].split(' ')[1]} {s}" for t, s, m, _, _ in rows["fitted"] if m == metric]
        x = np.arange(len(labels))
        for offset, (label, found) in zip((-0.2, 0.2), rows.items()):
            ax.bar(x + offset, [ours - paper for _, _, m, ours, paper in found if m == metric], width=0.4,
                   label=label)
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_ylabel(f"{units[metric][0]}: ours - paper ({units[metric][1]})", fontsize=8)
        ax.legend(fontsize=8)
    axes[0].set_title(f"{fit.title}: residuals, fitted and chosen")
    path = context.folder("figures") / f"{fit.name}.png"
    path.write_bytes(png_bytes(figure))
    return Figure(path, f"{fit.title}: ours minus the paper's, per metric, at the fitted and the chosen reading")


@dataclass(frozen=True)
class Damping:
    """Eq (9)'s closed loop with one friction: wn, zeta, and the linear step's overshoot with eq (10)'s
    pre-filter (eq (8)) and without it (eq (9)'s zero at Ki/Kp)."""

    friction_nm_s: float
    wn_rad_s: float
    zeta: float
    zero_rad_s: float
    overshoot_prefilter_pct: float
    overshoot_no_prefilter_pct: float


def damping(kp: float, ki: float, inertia_kg_m2: float, friction_nm_s: float) -> Damping:
    """:class:`Damping` of the speed PI (kp, ki) on ``1 / (J s + B)`` (eqs (6), (8)-(10))."""
    loop = second_order_from_pi(kp, ki, inertia_kg_m2, friction_nm_s)
    return Damping(friction_nm_s, loop.wn_rad_s, loop.zeta, ki / kp, 100.0 * step_overshoot(loop)[0],
                   100.0 * step_overshoot(loop, ki / kp)[0])


def bench_dampings() -> tuple[Damping, Damping]:
    """(with Table I's 0.05 N.m.s, with the bench's preset friction), eq (7)'s gains, Table I's inertia."""
    from harness.api import load_scenario

    scenario = load_scenario(TABLE2)
    gains, motor = scenario.controller.gains, scenario.plant.motor
    return tuple(damping(gains.kp_nm_s_per_rad, gains.ki_nm_per_rad, motor.inertia_kg_m2, b)
                 for b in (TABLE1_FRICTION_NM_S, motor.viscous_friction_nm_s))


def _damping_reproduction(context: StudyContext) -> Reproduction:
    table1, bench = bench_dampings()
    comparisons = []
    for label, d in (("B = 0.05 (Table I)", table1), (f"B = {bench.friction_nm_s:g} (bench)", bench)):
        comparisons += [
            Comparison(f"zeta, {label}", "1", d.zeta, 0.707, 0.005 if d is table1 else None,
                       "" if d is table1 else "the PI was tuned with Table I's B; the bench's B is 1000x lower"),
            Comparison(f"wn, {label}", "rad/s", d.wn_rad_s),
            Comparison(f"linear M_p with eq (10)'s pre-filter, {label}", "%", d.overshoot_prefilter_pct),
            Comparison(f"linear M_p without the pre-filter, {label}", "%", d.overshoot_no_prefilter_pct),
        ]
    notes = (f"Eq (9)'s denominator J s^2 + (B + Kp) s + Ki with eq (7)'s Kp, Ki and Table I's J: "
             f"wn = sqrt(Ki/J) = {table1.wn_rad_s:.1f} rad/s whatever B; zeta = (B + Kp) / (2 J wn) = "
             f"{table1.zeta:.4f} with Table I's B = 0.05 (the root-locus design's 0.707) and {bench.zeta:.4f} with "
             f"the bench's {bench.friction_nm_s:g} N.m.s (docs/decisions.md: Table I's friction read as a "
             f"misprint). The small-step (linear) overshoot moves from {table1.overshoot_prefilter_pct:.2f} % to "
             f"{bench.overshoot_prefilter_pct:.2f} % with the pre-filter, and from "
             f"{table1.overshoot_no_prefilter_pct:.2f} % to {bench.overshoot_no_prefilter_pct:.2f} % without it. "
             "Tables II and III's steps saturate: their overshoot is the anti-windup's, not this linear one.")
    return Reproduction(ESPINA, "eq (9)", "the speed loop's damping: Table I's friction and the bench's",
                        tuple(comparisons), figures=(_damping_figure(context, table1, bench),), notes=notes)


def _damping_figure(context: StudyContext, table1: Damping, bench: Damping) -> Figure:
    from harness.plotting import new_figure, png_bytes

    t_s = np.linspace(0.0, 0.03, 3001)
    figure, (ax,) = new_figure()
    for d in (table1, bench):
        for prefilter in (True, False):
            ax.plot(t_s * 1e3, _linear_step(d, t_s, prefilter),
                    label=f"B = {d.friction_nm_s:g} N.m.s, {'with' if prefilter else 'without'} pre-filter "
                          f"(zeta = {d.zeta:.3f})")
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("speed / step")
    ax.set_title("eq (9): the linear step response of the speed loop")
    ax.legend(fontsize=8)
    path = context.folder("figures") / "damping.png"
    path.write_bytes(png_bytes(figure))
    return Figure(path, "The speed loop's linear step response (eqs (8)-(10)) with Table I's friction and the "
                        "bench's, with and without eq (10)'s pre-filter")


def _linear_step(d: Damping, t_s: np.ndarray, prefilter: bool) -> np.ndarray:
    sigma, wd = d.zeta * d.wn_rad_s, d.wn_rad_s * math.sqrt(1.0 - d.zeta**2)
    decay = np.exp(-sigma * t_s)
    step = 1.0 - decay * (np.cos(wd * t_s) + sigma / wd * np.sin(wd * t_s))
    if prefilter:
        return step
    return step + d.wn_rad_s**2 / wd * decay * np.sin(wd * t_s) / d.zero_rad_s
