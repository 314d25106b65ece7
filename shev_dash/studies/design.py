"""What a study runs: its parameter variations, the design of its points, and the
constraints of a calibration.

A variation is `section.key=v1,v2,...` (values read as TOML, like an override) or
`section.key=start:stop:count` (evenly spaced, ends included). A grid design is every
combination of the variations, a random design draws `count` points (a list by choice, a
range uniformly between its ends); either is crossed with the strategies, so strategies
meet the same points. Every value is checked against its parameter's type and bounds
before anything runs, and named when it is wrong; a point whose values do not go together
(a thermostat's soc_on above its soc_off) fails alone, with the reason in its row.

A constraint is `expression comparison expression` over the run summary's figures,
numbers, `+ - * /`, parentheses and `abs()`: parsed by the grammar below, never evaluated as
Python.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass
from typing import Any

from sim_core.cache import digest
from sim_core.errors import TOML_ERRORS, InputError, ParameterError
from sim_core.params import field_of
from sim_core.paramspec import coerce_field

DESIGNS = ("grid", "random")


@dataclass(frozen=True)
class Variation:
    """One varied parameter: its values (a list), or a range (start, stop, count)."""
    key: str
    values: tuple = ()
    span: tuple[float, float, int] | None = None

    @property
    def size(self) -> int:
        """How many values a grid takes from it (counted, not built)."""
        return len(self.values) if self.span is None else self.span[2]

    def grid_values(self) -> tuple:
        if self.span is None:
            return self.values
        start, stop, count = self.span
        if count == 1:
            return (self._typed(start),)
        return tuple(self._typed(start + (stop - start) * i / (count - 1)) for i in range(count))

    def draw(self, rng) -> Any:
        if self.span is None:
            return self.values[int(rng.integers(len(self.values)))]
        start, stop, _ = self.span
        return self._typed(float(rng.uniform(start, stop)))

    def _typed(self, value: float):
        return int(round(value)) if _is_int(self.key) else value


def _is_int(dotted: str) -> bool:
    return field_of(dotted).type in ("int", int)


def _check(dotted: str, value: Any) -> Any:
    return coerce_field(dotted.partition(".")[0], field_of(dotted), value)


def parse_variation(text: str) -> Variation:
    """`section.key=a,b,c` or `section.key=start:stop:count`."""
    if "=" not in text:
        raise ParameterError(text, "a variation must look like section.key=a,b,c or section.key=start:stop:count")
    dotted, _, raw = (part.strip() for part in text.partition("="))
    field_of(dotted)  # the name first: an unknown one is named before its values
    if re.fullmatch(r"[^,:]+:[^,:]+:[^,:]+", raw):
        start, stop, count = raw.split(":")
        try:
            start_v, stop_v, count_v = float(start), float(stop), int(count)
        except ValueError:
            raise ParameterError(dotted, f"a range is start:stop:count with numbers and a whole count, got {raw!r}") from None
        if count_v < 1:
            raise ParameterError(dotted, f"a range needs a count >= 1, got {count_v}")
        for end in (start_v, stop_v):
            _check(dotted, int(round(end)) if _is_int(dotted) else end)
        return Variation(dotted, span=(start_v, stop_v, count_v))
    values = []
    for item in raw.split(","):
        item = item.strip()
        if not item:
            raise ParameterError(dotted, f"an empty value in {raw!r}")
        try:
            value = tomllib.loads(f"v = {item}")["v"]
        except TOML_ERRORS:
            value = item
        values.append(_check(dotted, value))
    return Variation(dotted, values=tuple(values))


def design_size(variations: list[Variation], strategies: list[str], design: str = "grid", count: int = 0) -> int:
    """How many points the design has, counted from the variations' sizes without building one."""
    if design not in DESIGNS:
        raise ParameterError("design", f"must be one of {', '.join(DESIGNS)}, got {design!r}")
    return (math.prod(v.size for v in variations) if design == "grid" else count) * len(strategies)


def design_points(variations: list[Variation], strategies: list[str], design: str = "grid", count: int = 0,
                  seed: int = 0, limit: int | None = None) -> list[dict]:
    """The points: dicts of `section.key` values (with `controller.strategy`), in run order.
    A design of more than `limit` points is refused before any is built."""
    import numpy as np
    size = design_size(variations, strategies, design, count)
    if limit is not None and size > limit:
        raise ParameterError("vary" if design == "grid" else "points", f"the design has {size} points; the limit is {limit}")
    keys = [v.key for v in variations]
    if len(set(keys)) != len(keys):
        raise ParameterError(next(k for k in keys if keys.count(k) > 1), "is varied twice")
    if "controller.strategy" in keys:
        raise ParameterError("controller.strategy", "vary the strategy with --strategy")
    if design == "grid":
        combos = list(itertools.product(*(v.grid_values() for v in variations)))
    else:
        if count < 1:
            raise ParameterError("points", f"a random design needs a number of points >= 1, got {count}")
        rng = np.random.default_rng(seed)
        combos = [tuple(v.draw(rng) for v in variations) for _ in range(count)]
    return [dict(zip(keys, combo), **{"controller.strategy": name}) for combo in combos for name in strategies]


def point_id(values: dict, setting: dict) -> str:
    """A point's identity: its values and everything else its result depends on (vehicle,
    cycle, run settings). A resumed study skips the points whose identity it holds."""
    return digest(json.dumps({"values": values, **setting}, sort_keys=True, default=str))


# ----- the constraint grammar ------------------------------------------------------------------

COMPARISONS = ("<=", ">=", "==", "<", ">")
_TOKEN = re.compile(r"\s*(?:(?P<number>\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)"
                    r"|(?P<name>[A-Za-z_][A-Za-z0-9_.]*)|(?P<op><=|>=|==|[-+*/()<>]))")


class _Parser:
    """expression := term (('+'|'-') term)* ; term := factor (('*'|'/') factor)* ;
    factor := number | key | abs '(' expression ')' | '(' expression ')' | '-' factor.
    The tree is nested tuples: ('num', x), ('key', name), ('abs', e), ('neg', e), (op, a, b)."""

    def __init__(self, text: str, keys: set[str]):
        self.text, self.keys, self.tokens, pos = text, keys, [], 0
        while pos < len(text):
            m = _TOKEN.match(text, pos)
            if not m or m.end() == pos:
                if text[pos:].strip() == "":
                    break
                raise InputError("constraint", f"cannot read {text[pos:].strip()!r} in {text!r}")
            kind = m.lastgroup
            self.tokens.append((kind, m.group(kind)))
            pos = m.end()
        self.at = 0

    def peek(self):
        return self.tokens[self.at] if self.at < len(self.tokens) else (None, None)

    def take(self, value=None):
        token = self.peek()
        if token[0] is None or (value is not None and token[1] != value):
            raise InputError("constraint", f"expected {value or 'more'} in {self.text!r}")
        self.at += 1
        return token

    def expression(self):
        tree = self.term()
        while self.peek()[1] in ("+", "-"):
            tree = (self.take()[1], tree, self.term())
        return tree

    def term(self):
        tree = self.factor()
        while self.peek()[1] in ("*", "/"):
            tree = (self.take()[1], tree, self.factor())
        return tree

    def factor(self):
        kind, value = self.take()
        if kind == "number":
            return ("num", float(value))
        if value == "-":
            return ("neg", self.factor())
        if value == "(":
            tree = self.expression()
            self.take(")")
            return tree
        if kind == "name" and value == "abs":
            self.take("(")
            tree = self.expression()
            self.take(")")
            return ("abs", tree)
        if kind == "name":
            if value not in self.keys:
                raise InputError("constraint", f"unknown figure {value!r} in {self.text!r} (known: {', '.join(sorted(self.keys))})")
            return ("key", value)
        raise InputError("constraint", f"unexpected {value!r} in {self.text!r}")


def _value(tree, figures: dict) -> float:
    kind = tree[0]
    if kind == "num":
        return tree[1]
    if kind == "key":
        value = figures.get(tree[1])
        return float("nan") if value is None else float(value)
    if kind == "abs":
        return abs(_value(tree[1], figures))
    if kind == "neg":
        return -_value(tree[1], figures)
    a, b = _value(tree[1], figures), _value(tree[2], figures)
    if kind == "/":
        return a / b if b != 0 else float("nan")
    return a + b if kind == "+" else a - b if kind == "-" else a * b


@dataclass(frozen=True)
class Constraint:
    """`left comparison right`; `violation(figures)` is <= 0 when it holds (optuna's
    convention), by how much it fails otherwise, and infinite when a figure is missing."""
    text: str
    left: tuple
    comparison: str
    right: tuple

    def violation(self, figures: dict) -> float:
        a, b = _value(self.left, figures), _value(self.right, figures)
        if math.isnan(a) or math.isnan(b):
            return math.inf
        if self.comparison in ("<=", "<"):
            gap = a - b
        elif self.comparison in (">=", ">"):
            gap = b - a
        else:
            gap = abs(a - b)
        if self.comparison in ("<", ">") and gap == 0.0:
            return math.ulp(abs(a)) or 5e-324  # strict: equality fails, by the least amount
        return gap


def parse_constraint(text: str, keys: set[str]) -> Constraint:
    """A constraint over the figures `keys` (the run summary's numbers)."""
    parser = _Parser(text, keys)
    left = parser.expression()
    comparison = parser.take()[1]
    if comparison not in COMPARISONS:
        raise InputError("constraint", f"expected one of {' '.join(COMPARISONS)} in {text!r}, got {comparison!r}")
    right = parser.expression()
    if parser.peek()[0] is not None:
        raise InputError("constraint", f"unexpected {parser.peek()[1]!r} after the comparison in {text!r}")
    return Constraint(text, left, comparison, right)
