# Forward-dominant step on the edge of E(R) (eq. 25): c = b * [0.8 0.4 0.4 0.2], b = [10 4 4 pi/4], c^T R c = 1.
duration: 20.0
steps:
  - {t: 1.0, target: [8.0, 1.6, 1.6, 0.15707963267948966]}
