"""jaxvl.llm."""
