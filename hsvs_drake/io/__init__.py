"""Input and output: footage and `hsvs track`, MAVLink, the 3-D replay, video, figures and
atomic output files."""
