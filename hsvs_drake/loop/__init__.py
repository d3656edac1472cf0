"""The closed loop of the paper's Figure 7, assembled from named sub-diagrams."""
