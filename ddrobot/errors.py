"""Errors raised for a user's mistake (bad file, bad value): the CLI prints them as one line."""


class InputError(ValueError):
    """Bad user input: the message names the field, the value and what is allowed."""
