"""The shared mathematics: linear algebra, the tracking augmentation (eq. 2-3), reference models, frames."""
