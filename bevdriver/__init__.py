"""BEVDriver: the LLM-based end-to-end driving agent (model, training, inference). Filled in by later issues."""
