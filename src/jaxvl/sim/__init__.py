"""jaxvl.sim."""
