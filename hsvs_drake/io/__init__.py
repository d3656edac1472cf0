"""Input and output: recorded frames and their times, the tracking loop of `hsvs track`
and its poses.csv, MAVLink out, the 3-D replay, the --video recorder, figures, the
loop's Graphviz drawing and atomic output files."""
