"""Shared contracts of the environment-matting lab system (the error hierarchy)."""
