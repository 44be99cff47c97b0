"""Our plant against gym-electric-motor (GEM): wall seconds per simulated second.

Runs only in the benchmark environment (GEM is not a dependency of the product):

    benchmarks/setup-gem-env
    benchmarks/.venv-gem/bin/python benchmarks/gem_comparison.py

Both models get Table I's motor (R = 2.5 ohm, Ld = 8.3 mH, Lq = 8.6 mH,
psi = 0.046 Wb, p = 4, J = 0.8e-3 kg m^2, B = 5e-5 N.m.s) and advance 1 s of
simulated time in steps of tau, repetitions interleaved (GEM env, GEM system,
ours, GEM env, ...).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

SETUP = "benchmarks/setup-gem-env"
SOLVERS = {
    "dopri5": "integrates each tau with scipy.integrate.ode's adaptive dopri5 (its default for 'Cont-CC-PMSM-v0')",
    "euler": "takes one explicit Euler step per tau (its EulerSolver)",
}
SIMULATED_S = 1.0
OUR_TORQUE_NM = 0.1      # constant torque reference for our plant: ~125 rad/s after 1 s
GEM_UQ = 0.25            # constant normalised dq action (0, 0.25) for GEM: ~21 V on q, ~118 rad/s after 1 s
V_LIMIT_V = 84.85        # our converter's |v_dq| limit (plant.params.ConverterParameters)

DIFFERENCES = """\
What differs between the two models:
- solver: GEM {solver};
  ours is fixed-step RK4 with sub-steps of at most {substep_us:g} us ({substeps} per tau).
- control input: GEM's action is the converter's voltage (here a constant dq action through its
  DqToAbcActionProcessor into the averaged B6 bridge, abc <-> dq each step); ours is a torque
  reference into the drive's own continuous-time dq current PIs and the converter's vector limit,
  with an energy ledger integrated alongside (4 more states).
- step: GEM's env.step also normalises the state, checks its current constraint, draws a reference
  and computes a reward; 'GEM system' times env.unwrapped.physical_system.simulate alone.
- load: GEM's PolynomialStaticLoad with b = 5e-5 N.m.s (and j_load = 1e-12 kg m^2, it cannot be 0);
  ours: the same friction, no load. Neither trajectory is the other's: compare cost, not traces.
- at tau = 1 ms GEM holds the converter's abc voltages over a step in which the rotor turns by
  about p * omega * tau = 0.5 rad (electrical), so its dq voltage and its speed at 1 s differ from tau = 100 us."""


def gem_env(tau_s: float, solver: str):
    import gym_electric_motor as gem
    from gym_electric_motor import physical_systems as ps
    from gym_electric_motor.physical_system_wrappers import DqToAbcActionProcessor
    from gym_electric_motor.physical_systems.mechanical_loads import PolynomialStaticLoad

    u_sup = 2 * V_LIMIT_V  # the B6 bridge's phase voltage spans +-u_sup/2: |action| = 1 is our voltage limit
    return gem.make(
        "Cont-CC-PMSM-v0",
        motor=dict(motor_parameter=dict(r_s=2.5, l_d=8.3e-3, l_q=8.6e-3, psi_p=0.046, p=4, j_rotor=0.8e-3),
                   limit_values=dict(i=20.0, omega=400.0, u=u_sup),
                   nominal_values=dict(i=5.8, omega=314.16, u=u_sup)),
        load=PolynomialStaticLoad(load_parameter=dict(a=0.0, b=5e-5, c=0.0, j_load=1e-12), limits=dict(omega=400.0)),
        supply=dict(u_nominal=u_sup),
        ode_solver=ps.ScipyOdeSolver() if solver == "dopri5" else ps.EulerSolver(),
        tau=tau_s,
        physical_system_wrappers=(DqToAbcActionProcessor.make("PMSM"),),
        visualization=None,
    )


def time_gem_env(env, steps: int) -> tuple[float, float]:
    import numpy as np

    action = np.array([0.0, GEM_UQ])
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        (state, _ref), _reward, terminated, _truncated, _info = env.step(action)
        if terminated:
            raise SystemExit("benchmark: GEM's episode terminated (a constraint); the comparison is void")
    wall = time.perf_counter() - start
    system = env.unwrapped.physical_system
    return wall, float(state[system.state_names.index("omega")] * system.limits[0])


def time_gem_system(env, steps: int) -> tuple[float, float]:
    import numpy as np

    action = np.array([0.0, GEM_UQ])
    env.reset(seed=0)
    system = env.unwrapped.physical_system
    start = time.perf_counter()
    for _ in range(steps):
        state = system.simulate(action)
    wall = time.perf_counter() - start
    return wall, float(state[system.state_names.index("omega")] * system.limits[0])


def time_ours(drive, tau_s: float, steps: int) -> tuple[float, float]:
    drive.reset()
    start = time.perf_counter()
    for _ in range(steps):
        drive.step(OUR_TORQUE_NM, 0.0, tau_s)
    return time.perf_counter() - start, drive.speed_rad_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3, help="interleaved repetitions (3)")
    parser.add_argument("--tau", type=float, action="append", help="step in s (default: 1e-4 and 1e-3)")
    parser.add_argument("--solver", choices=tuple(SOLVERS), default="dopri5",
                        help="GEM's ODE solver: its default scipy dopri5, or its EulerSolver (one step per tau)")
    args = parser.parse_args()
    try:
        import gym_electric_motor  # noqa: F401
    except ImportError:
        print(f"gem_comparison: gym_electric_motor is not importable here; run {SETUP} and then "
              f"benchmarks/.venv-gem/bin/python benchmarks/gem_comparison.py", file=sys.stderr)
        raise SystemExit(2) from None
    from importlib import metadata

    from plant.pmsm_drive import PmsmDrive
    from plant.presets import load_preset

    params = load_preset("espina_table1")
    drive = PmsmDrive(params)
    print(f"gym-electric-motor {metadata.version('gym-electric-motor')}, solver {args.solver}; "
          f"{SIMULATED_S:g} s simulated per run, median [min, max] of {args.repeat}")
    print(f"{'tau':>6} {'model':11} {'wall s / sim s':>24} {'x ours':>7} {'speed at 1 s':>13}")
    for tau_s in args.tau or [1e-4, 1e-3]:
        steps = round(SIMULATED_S / tau_s)
        env = gem_env(tau_s, args.solver)
        runs: dict[str, list[tuple[float, float]]] = {"GEM env": [], "GEM system": [], "ours": []}
        for _ in range(args.repeat):
            runs["GEM env"].append(time_gem_env(env, steps))
            runs["GEM system"].append(time_gem_system(env, steps))
            runs["ours"].append(time_ours(drive, tau_s, steps))
        env.close()
        ours = statistics.median(w for w, _ in runs["ours"]) / SIMULATED_S
        for model, samples in runs.items():
            walls = [w / SIMULATED_S for w, _ in samples]
            median = statistics.median(walls)
            print(f"{tau_s * 1e6:4g}us {model:11} {median:8.3f} [{min(walls):6.3f}, {max(walls):6.3f}] "
                  f"{median / ours:7.2f} {samples[-1][1]:9.1f} rad/s")
    substep_s = params.integration.max_substep_s
    print(DIFFERENCES.format(solver=SOLVERS[args.solver], substep_us=substep_s * 1e6,
                             substeps=", ".join(str(max(1, math.ceil(t / substep_s - 1e-9)))
                                                for t in args.tau or [1e-4, 1e-3])))


if __name__ == "__main__":
    main()
