"""Robustness sweeps (``hil sweep``): a base scenario's strategies over axes of plant and scenario parameters.

- :mod:`harness.sweep.spec`: the sweep file (TOML): the base scenario, the axes, grid or seeded random sample;
- :mod:`harness.sweep.runner`: its points as lockstep runs on an executor (:mod:`harness.executors`), the
  journal a stopped sweep resumes from, the table;
- :mod:`harness.sweep.page`: the page: each score over each axis per strategy, heat maps, the spreads.
"""
