"""jaxvl.cli."""
