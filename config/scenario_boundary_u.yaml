# Full forward step on the edge of E(R) (eq. 25): c = [10 0 0 0], c^T R c = 1.
duration: 20.0
steps:
  - {t: 1.0, target: [10.0, 0.0, 0.0, 0.0]}
