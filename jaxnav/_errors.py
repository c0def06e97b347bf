"""The one exception type that jaxnav raises for bad input."""


class JaxnavError(ValueError):
    """Bad input, an infeasible request or a corrupted file.

    The message names the offending field and, for batches, the first
    offending index. The CLI prints it as one line and exits with status 2.
    """
