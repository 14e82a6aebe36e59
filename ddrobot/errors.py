"""Errors raised for a user's mistake (bad file, bad value): the CLI prints them as one line."""

__all__ = ["ClusterLost", "InputError"]


class InputError(ValueError):
    """Bad user input: the message names the field, the value and what is allowed."""


class ClusterLost(RuntimeError):
    """The Dask cluster went away mid-run; the finished work is kept and a rerun resumes."""
