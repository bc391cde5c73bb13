"""Data files of the simulated benchmark (a package so that wheels include them)."""
