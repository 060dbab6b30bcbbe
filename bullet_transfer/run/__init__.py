"""Orchestration: running the pipeline's stages over seeds, in this process or in workers.

``runner`` (``bullet-transfer run``: one run folder, its seeds' stage chains in parallel
workers) and ``sweep`` (``bullet-transfer sweep``: one complete run per seed, on ``backends``:
a local process pool or Ray) share ``workers`` (spawned worker pools, thread limits) and
``claim`` (a folder belongs to one config).
"""
