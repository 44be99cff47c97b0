"""Build hook: the data packages that pyproject.toml maps onto top-level folders are packages too.

pyproject.toml's ``[tool.setuptools.package-dir]`` installs the repository's ``dbc/`` and
``scenarios/`` as ``harness.dbc`` and ``harness.scenarios``, but ``packages.find`` only walks
the folders under ``harness/`` and ``plant/`` and so never sees them. This adds every package
that package-dir names to the packages found, for the wheel, the sdist and the editable
install alike (the editable finder maps them onto the checkout's folders). Everything else
is configured in pyproject.toml.
"""

from setuptools import setup
from setuptools.dist import Distribution


class BenchDistribution(Distribution):
    def parse_config_files(self, *args, **kwargs) -> None:
        super().parse_config_files(*args, **kwargs)
        mapped = [name for name in self.package_dir or {} if name and name not in self.packages]
        self.packages = [*self.packages, *mapped]


setup(distclass=BenchDistribution)
