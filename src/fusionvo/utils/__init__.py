"""Helpers of the training entry point: logger media dispatch, run-directory files, resumable loading."""
