# Sideways and descending on the edge of E(R): c = [0, 2 sqrt 2, -2 sqrt 2, 0], c^T R c = 1.
duration: 20.0
steps:
  - {t: 1.0, target: [0.0, 2.8284271247461903, -2.8284271247461903, 0.0]}
