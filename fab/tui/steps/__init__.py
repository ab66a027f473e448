"""The five steps of the way, one module each."""
