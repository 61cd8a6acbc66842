"""jaxvl.tasks."""
