"""Running a scenario: simulate, the log and its metrics."""
