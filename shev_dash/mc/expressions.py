"""Expressions over signals: calculated signals and the recorder's trigger conditions, as
CANape's formulas and INCA's trigger conditions are written.

An expression is Python's syntax for arithmetic and comparison over signal names and numbers,
parsed by `ast` and checked against a whitelist before anything is evaluated: names are the
signals (and the calculated signals defined before it), calls are the functions of
`FUNCTIONS`, and nothing else is accepted (no attribute, subscript, lambda, comprehension,
string or keyword). No Python `eval` ever runs it: `Expression.evaluate` walks the checked tree
and computes each node with numpy on whole columns, so one call costs the same for a row or a
block of rows. A refused expression raises `ExpressionError` with the column (1-based) of the
fault.

Operators: `+ - * / // % **`, unary `-` and `+`, comparisons (`<`, `<=`, `==`, `!=`, `>`,
`>=`, chained as in Python), `and`, `or`, `not` (element-wise). Functions of whole columns:
`abs`, `sqrt`, `exp`, `log`, `min(a, b)`, `max(a, b)`, `clip(x, low, high)`,
`where(condition, a, b)`; and of the samples before each one (they carry their past across the
blocks a `Stream` is given): `mean(x, seconds)` (the trailing mean over that window),
`derivative(x)` (per second, between a sample and the one before), `delay(x, seconds)` (the
value that many seconds earlier), `held(condition, seconds)` (true once the condition has held
that long: a debounce).
"""

from __future__ import annotations

import ast
import math
import re
from dataclasses import dataclass

import numpy as np

from sim_core.errors import InputError

MAX_LENGTH = 500  # characters of an expression
MAX_NODES = 200  # of its tree
MAX_WINDOW_S = 600.0  # the longest window a function may look back over
NAME = re.compile(r"^[a-z][a-z0-9_]{0,47}$")  # a calculated signal's name (as the catalogue's are written)


class ExpressionError(InputError):
    """A refused expression; `column` is where the fault is (1-based), `message` says what."""

    def __init__(self, field: str, text: str, column: int, message: str):
        super().__init__(field, f"{message} at column {column}: {text}")
        self.column, self.reason = column, message


PLAIN_FUNCTIONS = {  # name -> (arguments, numpy function)
    "abs": (1, np.abs), "sqrt": (1, np.sqrt), "exp": (1, np.exp), "log": (1, np.log),
    "min": (2, np.minimum), "max": (2, np.maximum), "clip": (3, np.clip), "where": (3, np.where),
}
WINDOW_FUNCTIONS = {"mean": 2, "derivative": 1, "delay": 2, "held": 2}  # functions of the past samples
FUNCTIONS = set(PLAIN_FUNCTIONS) | set(WINDOW_FUNCTIONS)

_BINARY = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide,
           ast.FloorDiv: np.floor_divide, ast.Mod: np.mod, ast.Pow: np.power}
_COMPARE = {ast.Lt: np.less, ast.LtE: np.less_equal, ast.Eq: np.equal, ast.NotEq: np.not_equal,
            ast.Gt: np.greater, ast.GtE: np.greater_equal}


@dataclass(frozen=True)
class Expression:
    """A checked expression: its text, the signals it reads, and how far back it looks (the
    longest window of its functions, in seconds)."""
    text: str
    tree: ast.Expression
    names: frozenset[str]
    reach_s: float

    @classmethod
    def parse(cls, text: str, known, field: str = "expression") -> "Expression":
        """`text` checked against the whitelist, its names against `known` (a container of
        the signal names it may read); ExpressionError naming the column of the first fault."""
        if not isinstance(text, str) or not text.strip():
            raise ExpressionError(field, str(text), 1, "an expression is needed")
        if len(text) > MAX_LENGTH:
            raise ExpressionError(field, text[:40] + "...", MAX_LENGTH + 1, f"longer than {MAX_LENGTH} characters")
        try:
            tree = ast.parse(text.strip(), mode="eval")
        except SyntaxError as exc:  # (Python gives no offset for an expression cut short: its end)
            raise ExpressionError(field, text, exc.offset or len(text.strip()) + 1, exc.msg) from None
        names: set[str] = set()
        reach = [0.0]
        count = sum(1 for _ in ast.walk(tree))
        if count > MAX_NODES:
            raise ExpressionError(field, text, 1, f"more than {MAX_NODES} terms")
        _check(tree.body, text.strip(), field, known, names, reach)
        return cls(text.strip(), tree, frozenset(names), reach[0])

    def evaluate(self, columns: dict, raster_s: float, past: dict | None = None) -> np.ndarray:
        """The expression on `columns` (name -> array, all one length; the rows of one
        raster), as float64 (a condition: 1.0 or 0.0). `past`: the carried state of the window
        functions (`Stream` keeps it); without it each block stands alone."""
        length = len(next(iter(columns.values()))) if columns else 1
        result = _Evaluator(columns, raster_s, past if past is not None else {}, length).visit(self.tree.body)
        return np.broadcast_to(np.asarray(result, dtype=float), (length,)).astype(float)


def _check(node, text: str, field: str, known, names: set, reach: list) -> None:
    def refuse(at, message):
        raise ExpressionError(field, text, getattr(at, "col_offset", 0) + 1, message)

    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)) or not math.isfinite(node.value):
            refuse(node, "only numbers may be written")
    elif isinstance(node, ast.Name):
        if node.id not in known:
            refuse(node, f"unknown signal {node.id!r}")
        names.add(node.id)
    elif isinstance(node, ast.BinOp):
        if type(node.op) not in _BINARY:
            refuse(node, "unknown operator")
        _check(node.left, text, field, known, names, reach)
        _check(node.right, text, field, known, names, reach)
    elif isinstance(node, ast.UnaryOp):
        if not isinstance(node.op, (ast.USub, ast.UAdd, ast.Not)):
            refuse(node, "unknown operator")
        _check(node.operand, text, field, known, names, reach)
    elif isinstance(node, ast.BoolOp):
        for value in node.values:
            _check(value, text, field, known, names, reach)
    elif isinstance(node, ast.Compare):
        if any(type(op) not in _COMPARE for op in node.ops):
            refuse(node, "unknown comparison")
        for part in (node.left, *node.comparators):
            _check(part, text, field, known, names, reach)
    elif isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            refuse(node, f"unknown function (known: {', '.join(sorted(FUNCTIONS))})")
        if node.keywords:
            refuse(node.keywords[0].value, "arguments are given by position")
        wanted = PLAIN_FUNCTIONS[node.func.id][0] if node.func.id in PLAIN_FUNCTIONS else WINDOW_FUNCTIONS[node.func.id]
        if len(node.args) != wanted:
            refuse(node, f"{node.func.id} takes {wanted} argument{'s' if wanted > 1 else ''}")
        if node.func.id in ("mean", "delay", "held"):
            window = node.args[1]
            if not isinstance(window, ast.Constant) or isinstance(window.value, bool) \
                    or not isinstance(window.value, (int, float)) or not 0 < window.value <= MAX_WINDOW_S:
                refuse(window, f"{node.func.id}'s window is a number of seconds in (0, {MAX_WINDOW_S:g}]")
            reach[0] = max(reach[0], float(window.value))
            _check(node.args[0], text, field, known, names, reach)
        else:
            for argument in node.args:
                _check(argument, text, field, known, names, reach)
    else:
        refuse(node, "not allowed here (numbers, signals, operators, comparisons and the listed functions only)")


class _Evaluator:
    """Computes a checked tree on numpy columns (the tree was checked: every node is known)."""

    def __init__(self, columns: dict, raster_s: float, past: dict, length: int):
        self.columns, self.raster_s, self.past, self.length = columns, raster_s, past, length
        self.calls = 0  # each window call's own carried state, by its place in the tree

    def visit(self, node):
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return np.asarray(self.columns[node.id], dtype=float)
        if isinstance(node, ast.BinOp):
            with np.errstate(all="ignore"):
                return _BINARY[type(node.op)](self.visit(node.left), self.visit(node.right))
        if isinstance(node, ast.UnaryOp):
            value = self.visit(node.operand)
            if isinstance(node.op, ast.Not):
                return np.logical_not(_truth(value)).astype(float)
            return -value if isinstance(node.op, ast.USub) else +value
        if isinstance(node, ast.BoolOp):
            values = [_truth(self.visit(v)) for v in node.values]
            combine = np.logical_and if isinstance(node.op, ast.And) else np.logical_or
            out = values[0]
            for value in values[1:]:
                out = combine(out, value)
            return out.astype(float)
        if isinstance(node, ast.Compare):
            left, out = self.visit(node.left), None
            for op, right_node in zip(node.ops, node.comparators):
                right = self.visit(right_node)
                part = _COMPARE[type(op)](left, right)
                out = part if out is None else np.logical_and(out, part)
                left = right
            return np.asarray(out).astype(float)
        name = node.func.id
        if name in PLAIN_FUNCTIONS:
            args = [self.visit(a) for a in node.args]
            if name == "where":
                args[0] = _truth(args[0])
            with np.errstate(all="ignore"):
                return PLAIN_FUNCTIONS[name][1](*args)
        key = (name, self.calls)
        self.calls += 1
        values = np.broadcast_to(np.asarray(self.visit(node.args[0]), dtype=float), (self.length,))
        if name == "derivative":
            before = self.past.get(key, math.nan)
            self.past[key] = float(values[-1]) if len(values) else before
            return np.diff(np.concatenate(([before], values))) / self.raster_s
        rows = max(1, int(round(float(node.args[1].value) / self.raster_s)))
        if name == "held":
            run_before = self.past.get(key, 0)
            runs = _run_lengths(_truth(values), run_before)
            self.past[key] = int(runs[-1]) if len(runs) else run_before
            return (runs >= rows).astype(float)
        carried = self.past.get(key, np.full(rows, np.nan))
        joined = np.concatenate((carried, values))
        self.past[key] = joined[-rows:]
        if name == "delay":
            return joined[len(carried) - rows: len(joined) - rows]
        return _trailing_mean(joined, rows)[len(carried):]


def _truth(value) -> np.ndarray:
    return np.asarray(value, dtype=float) != 0.0


def _run_lengths(truth: np.ndarray, before: int) -> np.ndarray:
    """How many samples each one ends of an unbroken run of true (`before`: the run the block
    starts in)."""
    out = np.empty(len(truth), dtype=np.int64)
    run = before
    for i, t in enumerate(truth.tolist()):
        run = run + 1 if t else 0
        out[i] = run
    return out


def _trailing_mean(values: np.ndarray, rows: int) -> np.ndarray:
    """The mean of each sample and the `rows - 1` before it, of those that are numbers."""
    finite = np.isfinite(values)
    sums = np.concatenate(([0.0], np.cumsum(np.where(finite, values, 0.0))))
    counts = np.concatenate(([0], np.cumsum(finite)))
    stop = np.arange(1, len(values) + 1)
    start = np.maximum(stop - rows, 0)
    n = counts[stop] - counts[start]
    with np.errstate(all="ignore"):
        return np.where(n > 0, (sums[stop] - sums[start]) / n, np.nan)


class Stream:
    """An expression fed block after block of one raster (a recorder's rows): the window
    functions carry their past from one block to the next, so the result of the blocks is the
    result of the whole."""

    def __init__(self, expression: Expression, raster_s: float):
        self.expression, self.raster_s = expression, raster_s
        self.past: dict = {}

    def feed(self, columns: dict) -> np.ndarray:
        return self.expression.evaluate(columns, self.raster_s, self.past)


def check_name(name: str, taken, field: str = "name") -> str:
    """A calculated signal's name: lower case, digits and `_`, starting with a letter, not a
    signal's name already (`taken`)."""
    if not isinstance(name, str) or not NAME.match(name):
        raise InputError(field, f"must be lower case letters, digits and _, starting with a letter (at most 48), got {name!r}")
    if name in taken:
        raise InputError(field, f"{name!r} is a signal of the rig already")
    return name
