"""The bundled scenarios (NAME.toml, see README.md), installed as the data package ``harness.scenarios``.

pyproject.toml maps this folder onto that package; harness.resources.scenario_path(NAME) and
scenario_names() find the files wherever harness is installed. This file only makes the folder
a package (an editable install cannot import it otherwise); there is no code here.
"""
