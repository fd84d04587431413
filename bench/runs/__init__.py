"""What one run is: the suites that define runs (``suites``), training a method for a run
(``training``) and the RunResult file a run leaves (``results``)."""
