"""Helpers of the training entry point: media for the loggers, the run directory's files."""
