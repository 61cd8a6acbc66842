"""jaxvl.solve."""
