# The paper's step with every sign but v reversed, on the edge of E(R): c = [-5, 2, -2, -pi/8], c^T R c = 1.
duration: 20.0
steps:
  - {t: 1.0, target: [-5.0, 2.0, -2.0, -0.39269908169872414]}
