# The paper's test as a scenario file: steps on [u v w psi] at t = 1 s (c^T R c = 1, on the edge of eq. 25's set).
duration: 20.0
steps:
  - t: 1.0
    target: [5.0, 2.0, 2.0, 0.39269908169872414]
