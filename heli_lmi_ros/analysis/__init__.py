"""Figures of merit, design comparison, excitation signals and identification."""
