# Sideways-dominant step backwards on the edge of E(R): c = b * [-0.4 0.8 -0.2 0.4], b = [10 4 4 pi/4], c^T R c = 1.
duration: 20.0
steps:
  - {t: 1.0, target: [-4.0, 3.2, -0.8, 0.3141592653589793]}
