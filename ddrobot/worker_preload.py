"""What the embedded cluster's fork server loads once, before it forks any worker
(:func:`ddrobot.sweep.start_worker_server`): the engine and the analysis, Dask's worker, and the
loop's compiled kernels from numba's cache. Importing it has that effect and no other."""

__all__: list[str] = []  # nothing to import from it

import distributed  # noqa: F401 (the worker's own modules)

import ddrobot.analysis  # noqa: F401 (a tuning trial's linear checks)
from ddrobot.simulation import compile_kernels

compile_kernels(announce=False)  # the parent process announces a compile
