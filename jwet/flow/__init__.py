"""Two-phase flow: the moving-capacitor pore-network model (MODEL_NOTES §4–5).

Among its modules, :mod:`jwet.flow.capillary` holds the capillary thresholds of the
Cieplak–Robbins events (burst, touch, overlap) and the pressure laws of a meniscus.
"""
