"""Batch experiments: a grid of run configurations executed on a process pool or Ray, into a store.

grid.py reads and checks the grid file; identity.py hashes each run's configuration; store.py is
the SQLite results store; local.py and ray_engine.py execute; worker.py is one run in a worker;
driver.py ties them together; report.py turns a store into tables, files and plots.
"""
from .driver import BatchOptions, BatchSummary, plan, run_batch
from .grid import Grid, load_grid, parse_grid
from .store import ResultStore

__all__ = ["BatchOptions", "BatchSummary", "Grid", "ResultStore", "load_grid", "parse_grid", "plan", "run_batch"]
