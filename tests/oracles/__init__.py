"""Test oracles: plain reference versions of formulas the package runs in a faster form."""
