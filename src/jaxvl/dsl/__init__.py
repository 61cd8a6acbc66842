"""jaxvl.dsl."""
