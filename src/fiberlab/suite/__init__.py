"""The validation suite: the paper's parameter grid simulated, stored, measured and reported."""
