"""Studies derived from the model: linearization and stability margins (`margins`), the
margins-vs-simulation cross-check (`crosscheck`), EKF consistency (`consistency`),
parameter sweeps (`sweep`) and error budgets (`budget`); their shared plumbing: the one
identity of a run (`identity`), the run table (`table`) and the executor (`executor`)."""
