"""Errors raised for bad input (each one names the field, or file row/column, at fault) and
for a model that cannot go on; and TOML read with such errors."""

import tomllib

TOML_ERRORS = (tomllib.TOMLDecodeError, ValueError, RecursionError)  # bad syntax, a 5000-digit integer, [[[[...]]]]


class InputError(ValueError):
    """Bad user input: `field` names what was wrong, the message says why."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self):
        # what a worker process raises reaches its parent whole (the default would call
        # __init__ with the one formatted string)
        return type(self), (self.field, self.message)


class ParameterError(InputError):
    """A parameter value, file or override is invalid."""


class CycleError(InputError):
    """A driving-cycle file is malformed (field is `file:row N, column C`)."""


class ModelError(RuntimeError):
    """The model reached a state it cannot continue from (the message says which)."""


def toml_of(text: str, where: str) -> dict:
    """`text` read as TOML; ParameterError naming `where` for anything tomllib cannot read
    (bad syntax, an integer of thousands of digits, tables nested thousands deep)."""
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise ParameterError(where, "not valid TOML: its tables or lists are nested too deep") from None
    except TOML_ERRORS as exc:
        raise ParameterError(where, f"not valid TOML: {str(exc)[:200]}") from None
