"""Errors perception raises on input it cannot analyse."""


class InputError(ValueError):
    """An array or parameter perception cannot work with (shape, length, period, ...)."""
