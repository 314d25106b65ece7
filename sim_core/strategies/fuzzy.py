"""Fuzzy logic control strategy (Mamdani, scikit-fuzzy).

Inputs: battery SOC and the demanded DC-bus power; output: the APU's electrical power.
Membership functions and rules are data (`sim_core/data/fuzzy_rules.toml` or a user file).
Mamdani inference (min AND, max aggregation, centroid) is exact in scikit-fuzzy but costs
about 8 ms a call, so the strategy evaluates a surface precomputed over the whole input
grid and interpolates it bilinearly (well under a microsecond). The surface is scikit-fuzzy's
inference done for the whole grid at once in numpy (`mamdani`, held to scikit-fuzzy's own by
test, the centroids compiled): about 4 ms, so a live change of the rules' memberships, SOC
target or scales is in force at the loop's next frame; it is kept in memory by content.
"""

from __future__ import annotations

import functools
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from ..errors import ParameterError, toml_of
from ..kernel import RecordSpec, TableBank, kernel_function, lookup2
from ..maps import Table2D
from ..paramspec import spec
from .base import StrategyInputs, StrategyKernel

DEFAULT_RULE_FILE = Path(__file__).resolve().parent.parent / "data" / "fuzzy_rules.toml"
INPUTS = ("soc", "demand_power_kw")
OUTPUT = "apu_power_kw"
SHAPES = {"trimf": 3, "trapmf": 4}


@dataclass(frozen=True)
class FuzzyParams:
    soc_target: float = spec(0.7, "-", "SOC the rule base holds (centre of the middle SOC term)", gt=0.1, lt=0.9, live=True,
                             search=(0.62, 0.78), label="SOC target")
    membership_scale: float = spec(1.0, "-", "widens (> 1) or narrows (< 1) the SOC terms around the target", gt=0.2, le=5, live=True,
                                   search=(0.5, 3.0))
    demand_scale: float = spec(1.0, "-", "stretches the demand-power terms and their universe (> 1: each term spans more kW)",
                               ge=0.25, le=4, live=True, search=(0.5, 2.0))
    output_scale: float = spec(1.0, "-", "stretches the APU-power terms and their universe (> 1: each term asks for more kW)",
                               ge=0.25, le=4, live=True, search=(0.6, 1.6))
    rule_file: str = spec("", "path", "rule base (TOML); empty = the built-in one")


def load_rule_text(params: FuzzyParams, base_dir: str = ".") -> tuple[str, str]:
    """(text, source name) of the rule file the parameters name."""
    if not params.rule_file:
        return DEFAULT_RULE_FILE.read_text(), DEFAULT_RULE_FILE.name
    path = Path(params.rule_file)
    path = path if path.is_absolute() else Path(base_dir) / path
    try:
        return path.read_text(), path.name
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError("fuzzy.rule_file", f"cannot read {path}: {exc}") from None


@functools.lru_cache(maxsize=8)
def _parsed_toml(text: str, source: str) -> dict:
    """A rule file's TOML, parsed once per text: a live retune of the membership scale reads
    the same file again (2 ms a parse). Read only: `parse_rules` builds its own result."""
    return toml_of(text, f"fuzzy.rule_file ({source})")


def parse_rules(text: str, source: str, soc_target: float, membership_scale: float,
                demand_scale: float = 1.0, output_scale: float = 1.0) -> dict:
    """Validate a rule base and resolve SOC terms to absolute SOC; stretch the demand and
    output variables (universe and terms) by their scales. Errors name the entry."""
    data = _parsed_toml(text, source)
    variables = {}
    for group, names in (("inputs", INPUTS), ("output", (OUTPUT,))):
        block = data.get(group)
        if not isinstance(block, dict):
            raise ParameterError(f"{source}: [{group}]", "missing")
        for name in names:
            var = block.get(name)
            if not isinstance(var, dict):
                raise ParameterError(f"{source}: [{group}.{name}]", f"missing input or output {name!r}")
            stretch = {"soc": membership_scale, "demand_power_kw": demand_scale, OUTPUT: output_scale}[name]
            variables[name] = _variable(f"{source}: {group}.{name}", var, soc_target if name == "soc" else None, stretch)
        extra = sorted(set(block) - set(names))
        if extra:
            raise ParameterError(f"{source}: {group}.{extra[0]}", f"unknown variable (expected {', '.join(names)})")
    rules = data.get("rules")
    if not isinstance(rules, dict) or "columns" not in rules:
        raise ParameterError(f"{source}: [rules]", "missing, or without `columns`")
    columns = rules["columns"]
    demand_terms, soc_terms, out_terms = (set(variables[n]["terms"]) for n in ("demand_power_kw", "soc", OUTPUT))
    for c in columns:
        if c not in demand_terms:
            raise ParameterError(f"{source}: rules.columns",
                                 f"unknown term {c!r} of demand_power_kw (terms: {', '.join(sorted(demand_terms))})")
    table = {}
    for row, outs in rules.items():
        if row == "columns":
            continue
        if row not in soc_terms:
            raise ParameterError(f"{source}: rules.{row}", f"unknown term {row!r} of soc (terms: {', '.join(sorted(soc_terms))})")
        if not isinstance(outs, list) or len(outs) != len(columns):
            raise ParameterError(f"{source}: rules.{row}", f"needs {len(columns)} output terms, one per column")
        for c, o in zip(columns, outs):
            if o not in out_terms:
                raise ParameterError(f"{source}: rules.{row}", f"unknown term {o!r} of {OUTPUT} (terms: {', '.join(sorted(out_terms))})")
            table[(row, c)] = o
    if not table:
        raise ParameterError(f"{source}: [rules]", "has no rule rows")
    return {"variables": variables, "rules": table}


def _variable(where: str, var: dict, soc_target: float | None, scale: float) -> dict:
    """One variable's universe and terms. A SOC variable relative to the target is widened
    by `scale` around it (and clipped to its universe); any other variable is stretched by
    `scale`, universe and terms alike (a change of its unit, as it were)."""
    universe = var.get("universe")
    if (not isinstance(universe, list) or len(universe) != 3 or not all(isinstance(v, (int, float)) for v in universe)
            or not universe[0] < universe[1] or int(universe[2]) < 3):
        raise ParameterError(f"{where}.universe", f"must be [from, to, points] with from < to and >= 3 points, got {universe!r}")
    lo, hi, points = float(universe[0]), float(universe[1]), int(universe[2])
    relative = bool(var.get("relative_to_target", False))
    stretch = 1.0 if relative or soc_target is not None else scale
    lo, hi = lo * stretch, hi * stretch
    if relative and soc_target is None:
        raise ParameterError(f"{where}.relative_to_target", "only the soc input can be relative to the target")
    terms = var.get("terms")
    if not isinstance(terms, dict) or not terms:
        raise ParameterError(f"{where}.terms", "needs at least one term")
    resolved = {}
    for name, definition in terms.items():
        if (not isinstance(definition, list) or len(definition) != 2 or definition[0] not in SHAPES
                or not isinstance(definition[1], list) or len(definition[1]) != SHAPES.get(definition[0], -1)):
            raise ParameterError(f"{where}.terms.{name}", 'must be ["trimf", [a, b, c]] or ["trapmf", [a, b, c, d]]')
        pts = []
        for v in definition[1]:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"{where}.terms.{name}", f"point {v!r} is not a finite number")
            pts.append(min(max(soc_target + scale * v, lo), hi) if relative else float(v) * stretch)
        if any(b < a for a, b in zip(pts, pts[1:])):
            raise ParameterError(f"{where}.terms.{name}", f"points must not decrease, got {pts}")
        if not relative and (pts[0] < lo or pts[-1] > hi):
            raise ParameterError(f"{where}.terms.{name}", f"membership {pts} lies outside the universe [{lo}, {hi}]")
        resolved[name] = (definition[0], pts)
    return {"universe": (lo, hi, points), "terms": resolved}


def build_controller(rule_base: dict):
    """The scikit-fuzzy ControlSystem for a parsed rule base."""
    import skfuzzy as fuzz
    from skfuzzy import control as ctrl

    def universe(name):
        lo, hi, n = rule_base["variables"][name]["universe"]
        return np.linspace(lo, hi, n)

    variables = {name: ctrl.Antecedent(universe(name), name) for name in INPUTS}
    variables[OUTPUT] = ctrl.Consequent(universe(OUTPUT), OUTPUT, defuzzify_method="centroid")
    for name, var in variables.items():
        for term, (shape, pts) in rule_base["variables"][name]["terms"].items():
            var[term] = getattr(fuzz, shape)(var.universe, pts)
    rules = [ctrl.Rule(variables["soc"][s] & variables["demand_power_kw"][d], variables[OUTPUT][o])
             for (s, d), o in rule_base["rules"].items()]
    return ctrl.ControlSystem(rules)


def evaluate_exact(system, soc, demand_kw):
    """Exact Mamdani output (kW) through scikit-fuzzy; scalars or arrays."""
    from skfuzzy import control as ctrl
    sim = ctrl.ControlSystemSimulation(system, clip_to_bounds=True, cache=False)
    sim.input["soc"] = soc
    sim.input["demand_power_kw"] = demand_kw
    with warnings.catch_warnings():
        # scikit-fuzzy 0.5.0 calls np.maximum with a positional `out` (deprecated in numpy 2.4)
        warnings.simplefilter("ignore", DeprecationWarning)
        sim.compute()
    return sim.output[OUTPUT]


SURFACE_SOC_POINTS = 101


@functools.lru_cache(maxsize=16)
def _surface_cached(key: str) -> Table2D:
    """The surface for a rule base (`key`: its JSON), inferred once per process (a few
    milliseconds: a live retune waits for it)."""
    soc_axis, demand_axis, out = _infer_surface(key)
    return Table2D(soc_axis, demand_axis, out, name="fuzzy.surface")


def _infer_surface(key: str):
    """The Mamdani output over the whole input grid (SOC x demand kW, 1 kW apart)."""
    rule_base = json.loads(key)
    rule_base["rules"] = {tuple(k.split("|")): v for k, v in rule_base["rules"].items()}
    soc_axis = np.linspace(*rule_base["variables"]["soc"]["universe"][:2], SURFACE_SOC_POINTS)
    lo, hi, _ = rule_base["variables"]["demand_power_kw"]["universe"]
    demand_axis = np.linspace(lo, hi, int(round(hi - lo)) + 1)
    return soc_axis, demand_axis, mamdani(rule_base, soc_axis[:, None], demand_axis[None, :])  # the grid, by broadcasting


def distinct_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the distinct rows in the order they first come, the index of each row's among them):
    `np.unique(rows, axis=0, return_inverse=True)`'s grouping, by one compiled pass that
    hashes each row (numpy's axis-0 unique sorts the rows as structured values: 20 ms here;
    a lexsort of the columns 0.6 ms; this 0.1 ms)."""
    rows = np.ascontiguousarray(rows, dtype=float) + 0.0  # -0.0 becomes 0.0: equal rows, equal bits
    each = np.empty(len(rows), dtype=np.intp)
    firsts = _group_rows(rows, rows.view(np.uint64), each)
    return rows[firsts], each


@njit(cache=True)
def _group_rows(rows, bits, each):
    """Each row's group in `each` (open addressing on a hash of its bits, rows compared whole
    where hashes meet), and the index of each group's first row."""
    n, width = rows.shape
    size = 2
    while size < 2 * n:
        size *= 2
    slots = np.full(size, -1, dtype=np.intp)
    firsts = np.empty(n, dtype=np.intp)
    groups = 0
    for row in range(n):
        h = np.uint64(14695981039346656037)
        for c in range(width):
            h = (h ^ bits[row, c]) * np.uint64(1099511628211)
        # splitmix64's finish: the low bits the slot is taken from depend on every bit of the row
        h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(31)
        slot = np.intp(h & np.uint64(size - 1))
        while True:
            group = slots[slot]
            if group < 0:
                slots[slot] = groups
                firsts[groups] = row
                each[row] = groups
                groups += 1
                break
            first = firsts[group]
            same = True
            for c in range(width):
                if rows[row, c] != rows[first, c]:
                    same = False
                    break
            if same:
                each[row] = group
                break
            slot = (slot + 1) & (size - 1)
    return firsts[:groups]


@njit(cache=True)
def rule_strengths(soc_memberships, soc_at, demand_memberships, demand_at, rules, outputs):
    """Each output term's strength at each input point (points x `outputs`): the maximum over
    its rules of the minimum of the rule's two memberships (Mamdani's AND and OR). A point's
    memberships are the rows `soc_at` and `demand_at` of the inputs' memberships (points x
    terms); `rules` holds (SOC term, demand term, output term) by index."""
    strengths = np.zeros((len(soc_at), outputs))
    for point in range(len(soc_at)):
        a, b = soc_at[point], demand_at[point]
        for r in range(len(rules)):
            fired = min(soc_memberships[a, rules[r, 0]], demand_memberships[b, rules[r, 1]])
            if fired > strengths[point, rules[r, 2]]:
                strengths[point, rules[r, 2]] = fired
    return strengths


class NoRuleFires(ValueError):
    """An input of the grid that no rule covers: its output has no centroid."""


@functools.lru_cache(maxsize=256)
def sampled_membership(shape: str, points: tuple, lo: float, hi: float, n: int) -> np.ndarray:
    """A term's membership (scikit-fuzzy's `trimf` or `trapmf`) sampled on its universe, made
    once: a live retune changes one variable's terms, and the others' are the same arrays."""
    import skfuzzy as fuzz
    sampled = getattr(fuzz, shape)(np.linspace(lo, hi, n), list(points))
    sampled.setflags(write=False)
    return sampled


def mamdani(rule_base: dict, soc, demand_kw) -> np.ndarray:
    """scikit-fuzzy's Mamdani inference (`evaluate_exact`) for many inputs at once: its steps on
    its discrete universes, as numpy arrays over all the inputs. Each input is clipped to its
    universe and its memberships interpolated on the universe's samples (`interp_membership`);
    a rule's strength is the minimum of its two memberships, a term's the maximum of its
    rules'. As scikit-fuzzy does (`find_memberships`), the output universe gains the points
    where each term's sampled shape crosses its strength, each term is cut there, the cuts are
    joined by maximum, and the result is the centroid of that piecewise-linear shape, segment
    by segment as `defuzz.centroid` takes them, once for each distinct set of strengths.
    The two inputs broadcast against each other, and each is interpolated on its own: a grid
    (a column of SOC against a row of demand) costs its axes' memberships, not its points'.
    The result has the broadcast shape. scikit-fuzzy's own takes about 9 s for the 14,241
    points of a surface, this about 2-3 ms (tests/test_strategies.py holds the two together
    point by point)."""
    inputs = {"soc": np.atleast_1d(np.asarray(soc, dtype=float)), "demand_power_kw": np.atleast_1d(np.asarray(demand_kw, dtype=float))}
    input_shape = np.broadcast_shapes(*(x.shape for x in inputs.values()))
    memberships, at, term_index = {}, {}, {}
    for name, x in inputs.items():  # each input's memberships on its own points (points x terms)
        lo, hi, n = rule_base["variables"][name]["universe"]
        universe = np.linspace(lo, hi, n)
        clipped = np.clip(x, lo, hi).ravel()
        input_terms = rule_base["variables"][name]["terms"]
        term_index[name] = {term: j for j, term in enumerate(input_terms)}
        memberships[name] = np.column_stack([np.interp(clipped, universe, sampled_membership(shape, tuple(pts), lo, hi, n))
                                             for shape, pts in input_terms.values()])
        at[name] = np.broadcast_to(np.arange(x.size).reshape(x.shape), input_shape).ravel()  # each point's row
    terms = sorted(set(rule_base["rules"].values()))  # the output terms some rule fires
    rules = np.array([(term_index["soc"][s], term_index["demand_power_kw"][d], terms.index(out))
                      for (s, d), out in rule_base["rules"].items()], dtype=np.intp)
    strengths = rule_strengths(memberships["soc"], at["soc"], memberships["demand_power_kw"], at["demand_power_kw"],
                               rules, len(terms))
    # The output depends on the inputs only through the terms' strengths, and a grid has few
    # distinct ones (476 of the 14,241 points of the default rules' surface): each is inferred once.
    distinct, each = distinct_rows(strengths)
    lo, hi, n = rule_base["variables"][OUTPUT]["universe"]
    y = np.linspace(lo, hi, n)
    shapes = np.array([sampled_membership(kind, tuple(pts), lo, hi, n)
                       for kind, pts in (rule_base["variables"][OUTPUT]["terms"][t] for t in terms)])
    centroid = clipped_centroids(np.ascontiguousarray(distinct), y, shapes)
    if np.isnan(centroid).any():
        where = int(np.argmax(np.isnan(centroid)[each]))  # the first input whose strengths fire nothing
        soc_at, demand_at = (np.broadcast_to(x, input_shape).ravel()[where] for x in inputs.values())
        raise NoRuleFires(f"no rule fires at SOC {soc_at:.3f}, demand {demand_at:.1f} kW")
    return centroid[each].reshape(input_shape)


@njit(cache=True, error_model="numpy")
def clipped_centroids(strengths, y, shapes):
    """For each row of term strengths (rows x terms), the centroid of the output terms' shapes
    (terms x points, sampled on the universe `y`) each clipped at its strength and joined by
    maximum: scikit-fuzzy's `defuzz.centroid` of its aggregate. As scikit-fuzzy does
    (`_interp_universe_fast`, `find_memberships`), the universe gains the points where a
    term's sampled shape crosses its strength, the aggregate is taken at every point
    (linear in the shapes between samples) and the centroid is that of the piecewise-linear
    curve through them, trapezoid by trapezoid. NaN where no term has strength (no centroid).
    Compiled (numba): a surface's 500 rows take about a millisecond."""
    rows, terms = strengths.shape
    out = np.empty(rows)
    xs = np.empty(terms + 2)
    for r in range(rows):
        area = 0.0
        moment = 0.0
        for j in range(len(y) - 1):
            x0, x1 = y[j], y[j + 1]
            width = x1 - x0
            k = 0
            xs[k] = x0
            k += 1
            for t in range(terms):
                cut, a, b = strengths[r, t], shapes[t, j], shapes[t, j + 1]
                above_a = a > cut if cut == 0.0 else a >= cut
                above_b = b > cut if cut == 0.0 else b >= cut
                if above_a != above_b:  # the shape crosses its strength in this segment
                    at = x0 + (cut - a) * width / (b - a)
                    i = k
                    while i > 1 and xs[i - 1] > at:  # kept in order: at most `terms` points a segment
                        xs[i] = xs[i - 1]
                        i -= 1
                    xs[i] = at
                    k += 1
            xs[k] = x1
            k += 1
            m_prev = 0.0
            for i in range(k):
                f = (xs[i] - x0) / width
                m = 0.0
                for t in range(terms):
                    shape = shapes[t, j + 1] if i == k - 1 else shapes[t, j] + f * (shapes[t, j + 1] - shapes[t, j])
                    clipped = min(strengths[r, t], shape)
                    if clipped > m:
                        m = clipped
                if i:
                    dx, xa = xs[i] - xs[i - 1], xs[i - 1]
                    piece = 0.5 * dx * (m_prev + m)
                    area += piece
                    moment += dx * dx / 3.0 * (m + 0.5 * m_prev) + xa * piece  # the trapezoid's first moment about 0
                m_prev = m
        out[r] = moment / area if area > 0.0 else np.nan
    return out


def surface_for(rule_base: dict) -> Table2D:
    """Precomputed surface (SOC x demand kW -> APU kW), cached by the rule base's content."""
    key = json.dumps({"variables": rule_base["variables"],
                      "rules": {f"{s}|{d}": o for (s, d), o in sorted(rule_base["rules"].items())}}, sort_keys=True)
    return _surface_cached(key)


FUZZY_CONSTANTS = RecordSpec("FuzzyConstants", ("surface",))  # offset of the surface SOC x demand kW -> APU kW


@kernel_function
def fuzzy_apu_power_w(k, tables, u):
    """The Mamdani surface at (SOC, demand): what scikit-fuzzy's inference gives there."""
    return 1000.0 * lookup2(tables, int(k.surface), u.soc, u.demand_power_w / 1000.0)


FUZZY_KERNEL = StrategyKernel("fuzzy", None, FUZZY_CONSTANTS, fuzzy_apu_power_w)


class FuzzyStrategy:
    name = "fuzzy"

    def __init__(self, p: FuzzyParams, base_dir: str = ".", bank: TableBank | None = None, compiled: bool = False):
        self.p = p
        text, source = load_rule_text(p, base_dir)
        self.rule_base = parse_rules(text, source, p.soc_target, p.membership_scale, p.demand_scale, p.output_scale)
        try:
            self.surface = surface_for(self.rule_base)
        except NoRuleFires as exc:
            raise ParameterError("fuzzy.membership_scale",
                                 f"with these SOC terms some inputs fire no rule ({exc}); widen the terms "
                                 f"(a larger membership_scale) or cover them in {source}") from None
        self.bank = bank if bank is not None else TableBank()
        self.k = FUZZY_CONSTANTS.new(compiled)
        self.k.surface = self.surface.add_to(self.bank)

    def reset(self) -> None:
        pass

    def apu_power_w(self, u: StrategyInputs) -> float:
        return fuzzy_apu_power_w(self.k, self.bank.values, u)
