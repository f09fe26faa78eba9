# A longer sequence: forward, sideways, climb, turn, then back to hover.
duration: 40.0
steps:
  - {t: 1.0, target: [5.0, 0.0, 0.0, 0.0]}
  - {t: 8.0, target: [5.0, 2.0, 0.0, 0.0]}
  - {t: 15.0, target: [5.0, 2.0, -2.0, 0.0]}
  - {t: 22.0, target: [5.0, 2.0, -2.0, 0.39269908169872414]}
  - {t: 30.0, target: [0.0, 0.0, 0.0, 0.0]}
