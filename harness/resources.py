"""The bench's bundled data, found wherever harness is installed: the one place that looks for it.

In the repository the data lives in the top-level folders ``dbc/`` and ``scenarios/`` and in
``plant/presets/``. pyproject.toml installs the first two as the data packages
:data:`DBC_PACKAGE` and :data:`SCENARIO_PACKAGE` and the presets as package data of ``plant``;
an editable install (scripts/bootstrap) maps the same package names onto the checkout's
folders. So everything here goes through :mod:`importlib.resources`, never through the
working directory or the source tree's layout.

The presets are looked up by :mod:`plant.presets` (plant is the layer below harness and does
not import it); :func:`preset_path` and :func:`preset_names` pass that lookup on with the
bench's errors.

The paths returned are real files, for cantools and for messages that name the file: harness
must be installed unzipped, as pip installs it (a wheel put on ``sys.path`` as a zip raises
:class:`ResourceError`).
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from harness.errors import HilError, ScenarioError
from plant import presets

DBC_PACKAGE = "harness.dbc"
DBC_FILENAME = "hil_bench.dbc"
SCENARIO_PACKAGE = "harness.scenarios"


class ResourceError(HilError):
    """A bundled file is missing (an unknown name, or a broken install); names what is bundled."""


def _package_folder(package: str) -> Traversable | None:
    """The folder of a data package, or None if it is not installed."""
    try:
        return resources.files(package)
    except ModuleNotFoundError:
        return None


def _real_path(resource: Traversable) -> Path:
    if not isinstance(resource, Path):
        raise ResourceError(f"{resource}: harness is installed zipped; install it unzipped (pip does)")
    return resource


def dbc_path() -> Path:
    """The bench's DBC (``dbc/hil_bench.dbc`` in the repository); ResourceError if it is not installed."""
    folder = _package_folder(DBC_PACKAGE)
    if folder is None or not (folder / DBC_FILENAME).is_file():
        raise ResourceError(f"the bench's DBC ({DBC_PACKAGE}/{DBC_FILENAME}) is not installed; "
                            "reinstall hil-bench (pip install .)")
    return _real_path(folder / DBC_FILENAME)


def scenario_folder() -> Path:
    """The bundled scenarios' folder (``scenarios/`` in the repository); ResourceError if it is not installed."""
    folder = _package_folder(SCENARIO_PACKAGE)
    if folder is None or not folder.is_dir():
        raise ResourceError(f"the bundled scenarios ({SCENARIO_PACKAGE}) are not installed; "
                            "reinstall hil-bench (pip install .)")
    return _real_path(folder)


def _scenario_files() -> dict[str, Traversable]:
    folder = _package_folder(SCENARIO_PACKAGE)
    if folder is None:
        return {}
    return {entry.name.removesuffix(".toml"): entry for entry in folder.iterdir()
            if entry.name.endswith(".toml") and entry.is_file()}


def scenario_names() -> list[str]:
    """The bundled scenarios' names (``scenarios/NAME.toml``), sorted; empty if none are installed."""
    return sorted(_scenario_files())


def scenario_path(name: str) -> Path:
    """The file of the bundled scenario ``name`` (a name, never a path: nothing outside the bundled
    folder); ScenarioError listing the bundled ones if there is none."""
    files = _scenario_files()
    if name not in files:
        raise ScenarioError(f"{name}: no such bundled scenario (bundled scenarios: {', '.join(sorted(files)) or 'none'}; "
                            "a scenario file is given by a path with a slash or the .toml suffix)")
    return _real_path(files[name])


def preset_names() -> list[str]:
    """The bundled plant presets (``plant/presets/NAME.toml``), sorted."""
    return presets.preset_names()


def preset_path(name: str) -> Path:
    """The file of the bundled plant preset ``name``; ResourceError listing the bundled ones if there is none."""
    try:
        return presets.preset_path(name)
    except ValueError as err:
        raise ResourceError(str(err)) from err
