"""The package's exceptions."""


class ScenarioError(ValueError):
    """A scenario file or command-line argument is invalid; the message names the field."""
