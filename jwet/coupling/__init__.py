"""The one place where grains, network and flow meet."""
