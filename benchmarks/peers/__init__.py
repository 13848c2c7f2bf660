"""Peer codes (LAMMPS) for side-by-side benchmarks."""
