"""Running many runs: the grid and its executors (``runner``), the sandbox that contains submitted
agents (``sandbox``), and submissions with ``verify`` (``submissions``)."""
