"""hsvs-drake: model-based design of high-speed visual-servoing loops for quadrotors, in Drake."""

__version__ = "0.1.0"
