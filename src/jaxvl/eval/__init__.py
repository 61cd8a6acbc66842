"""jaxvl.eval."""
