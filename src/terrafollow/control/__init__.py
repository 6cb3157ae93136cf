"""Controllers: pure functions of observations, shared by simulation and real flight."""
