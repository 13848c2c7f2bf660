"""Measures of the granular state: grain stress, contact numbers, packing fraction."""
