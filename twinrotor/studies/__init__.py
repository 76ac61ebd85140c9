"""Studies that compare schemes on one question each: :mod:`.constraints` (does a constrained
controller keep the pitch inside a range that a PID of the same bandwidth leaves?)."""
