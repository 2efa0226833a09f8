"""Errors a user can act on. The CLI prints their message on one line, without a traceback."""


class PeJaxError(Exception):
    """Base class of every error pe-jax reports to a user."""


class MapError(PeJaxError, ValueError):
    """The map file (or a scenario in it) is malformed; the message names the problem."""


class GeometryError(PeJaxError):
    """A geometric construction failed on a map that passed validation (a degenerate configuration)."""
