"""Dynamixel Protocol 1.0 / 2.0 codec and servo control tables (as data)."""


class ModelFileError(ValueError):
    """A servo-model file cannot be used; the message names the file, the key and the value.

    Defined here, not in :mod:`~snake_hil.wire.dynamixel.control_table`, whose import loads the
    model files and may raise it: the command line tells it apart from a bug without that import."""
