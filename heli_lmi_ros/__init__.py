"""H-infinity LMI tracking control (K, L) of a small helicopter's linear model, with ROS 2 Jazzy nodes."""

import os

# Every matrix here is small (at most a few hundred rows): a threaded BLAS only adds contention, which on a
# loaded 2-core machine made the default synthesis 6x slower (benchmarks/bench_tracking.py: 10.2 s against
# 1.7 s).  Set before numpy loads its BLAS, and only where the user has not chosen.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
