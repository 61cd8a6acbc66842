"""jaxvl.viz."""
