"""The one exception type fiberlab raises for bad input."""


class FiberlabError(ValueError):
    """Invalid input: the message says which parameter is wrong and what is allowed."""
