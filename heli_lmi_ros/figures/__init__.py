"""PNG figures of runs, campaigns and identification (matplotlib)."""
