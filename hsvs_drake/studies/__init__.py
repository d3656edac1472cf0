"""Reusable studies built on the diagram: linearization and stability margins
(`margins`), the margins-vs-simulation cross-check (`crosscheck`), parameter sweeps
(`sweep`) and EKF consistency (`consistency`)."""
