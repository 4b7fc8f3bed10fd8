class SmaError(Exception):
    """Root of every error this project raises on purpose."""
