"""fab: from phone photos to a printed bas-relief with depth-of-field."""

__version__ = "0.1.0"
