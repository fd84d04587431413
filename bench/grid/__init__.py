"""Running many runs. The grid (``runner.run_grid``) puts together what to run (``specs``: each
``RunSpec``, ``plan``), one run (``run``), the executors (``executors``), what an output
directory already holds (``resume``), the ``--within`` time budget (``time_budget``) and what a
RunResult records of where it was made (``provenance``); the sandbox contains submitted agents
(``sandbox``, which runs ``run.run_one``); submissions and ``verify`` (``submissions``)."""
