"""Run many commands over a season of recordings: ``fsai run-many SPEC.yaml --out DIR``.

``spec`` parses and validates the SPEC, ``steps`` holds the step table, ``jobs`` expands
inputs x steps x grids into keyed jobs, ``runner`` runs one job in a worker, ``executors``
runs the job graph on a local process pool or a Ray cluster, ``season`` writes the report.
"""

from fsai_tools.errors import FsaiError


class RunManyError(FsaiError):
    """A SPEC, an executor or a run-many output folder cannot be used as asked (bad usage)."""

    exit_code = 2
