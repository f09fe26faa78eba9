"""The designs: K and L from the paper's SDPs, the tracking design, the LQI baseline, and the pipeline."""
