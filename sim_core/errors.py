"""Errors raised for bad input. Each one names the field (or file row/column) at fault."""


class InputError(ValueError):
    """Bad user input: `field` names what was wrong, the message says why."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


class ParameterError(InputError):
    """A parameter value, file or override is invalid."""


class CycleError(InputError):
    """A driving-cycle file is malformed (field is `file:row N, column C`)."""
