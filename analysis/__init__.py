"""The paper reproduction and the design studies, as scripts run from the repository root
(`python -m analysis.reproduce`, `python -m analysis.filter_study`, ...)."""
