"""The references every score is measured against: exact solvers, bounds and baselines (not learners)."""
