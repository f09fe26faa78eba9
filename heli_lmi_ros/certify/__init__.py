"""Independent certificates: continuous, sampled-data, stability margins, the loop that flies, vertices."""
