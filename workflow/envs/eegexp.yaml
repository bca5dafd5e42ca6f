# Software of every rule, for `snakemake --sdm conda` on a machine without the project's venv.
# The venv route (make setup) installs the same package with pip and is what CI uses.
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python=3.11
  - pip
  - pip:
      - -e ../..
