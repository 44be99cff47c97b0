"""The bench's DBC (hil_bench.dbc), installed as the data package ``harness.dbc``.

pyproject.toml maps this folder onto that package; harness.resources.dbc_path() finds the
file wherever harness is installed. This file only makes the folder a package (an editable
install cannot import it otherwise); there is no code here.
"""
