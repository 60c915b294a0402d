"""``python -m amot_cli ...``: the ``amot`` command, for an environment where the package is on
the path but not installed (no ``amot`` script), such as a checkout on ``PYTHONPATH``."""
from amot_cli.cli import main

main()
