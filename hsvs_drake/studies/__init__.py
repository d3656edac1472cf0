"""Studies built on the diagram: linearization, margins, sweeps, error propagation."""
