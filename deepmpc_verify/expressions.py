"""Safe arithmetic expressions for configs.

A config may write numbers as expressions (``pi/6``, ``0.1523/5``) and, for
uncertainty and nonlinear models, functions of the state names
(``0.2*sin(roll_angle)``). Nothing in a config is ever executed: the text is
parsed by :func:`ast.parse` in ``eval`` mode and the tree is walked against
a whitelist (numbers, ``+ - * / **``, unary signs, known names, a fixed
list of math functions with positional arguments). Everything else
(attributes, subscripts, calls of anything else, lambdas, comprehensions,
strings, keywords, dunder names) is rejected with :class:`ExpressionError`
before any evaluation. The accepted tree is rebuilt from small node classes
that know three evaluations: numpy (vectorised), interval arithmetic
(outward-rounded, for sound bounds) and sympy (for symbolic Jacobians).

All numeric literals become floats, so ``9**9**9`` or ``10**10**10``
overflows at once instead of building a huge integer; a literal that is not
a finite double (``1e999``, an integer of 400 digits) is refused when
parsed, and the text is at most :data:`MAX_LENGTH` characters, so no literal
is large enough to be slow to read.  The text must be ASCII (Python would
otherwise fold look-alike letters such as a fullwidth ``x`` into ``x``), and
the variable names given must be identifiers (the whole name: a trailing
newline is not part of one).

Exponents
---------
An exponent without state names (``2``, ``-1``, ``(1+2)``, ``1/3``,
``pi/4``) is *folded* when parsed: evaluated once in floats exactly as the
numpy evaluation would, and replaced by a :class:`Const`.  The numpy, interval,
sympy and CasADi evaluations then all see the same double.  An integer-valued
exponent is an integer power (defined and exact in sign for negative bases;
a negative one has a pole at 0); any other constant exponent is a real power,
defined for a base ``>= 0`` only; a variable exponent ``x**y`` is
``exp(y log x)``, defined for ``x > 0`` only.

Soundness of the interval evaluation
------------------------------------
:meth:`StateFunction.interval` uses :class:`certificates.interval_arithmetic.Interval`
(IEEE binary64, round to nearest, elementary functions within
``LIBM_ULPS`` = 4 ulps, see there): the enclosure contains the value at every
point of the box *where the expression is real*.  That it is real, finite
and (for ``f`` and ``g``) continuous on a box is proven separately by
:func:`expression_problems`; each whitelisted function has a class in
:data:`FUNCTION_CLASSES` saying which proof it needs.
"""

from __future__ import annotations

import ast
import keyword
import math
import re
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from certificates.interval_arithmetic import Interval, check_box, grid_cells

MAX_LENGTH = 2000
MAX_DEPTH = 60
MAX_NODES = 2000

CONSTANTS = {"pi": math.pi, "e": math.e}

#: A variable name: ASCII letters, digits and ``_``, starting with a letter (the whole string).
IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def is_identifier(name: object) -> bool:
    """``name`` is a whole identifier (``fullmatch``: ``"x\\n"`` is not), not a Python keyword."""
    return isinstance(name, str) and IDENTIFIER.fullmatch(name) is not None and not keyword.iskeyword(name)

#: name -> number of arguments
FUNCTIONS = {
    "sin": 1, "cos": 1, "tan": 1, "exp": 1, "log": 1, "sqrt": 1, "abs": 1,
    "tanh": 1, "sinh": 1, "cosh": 1, "atan": 1, "asin": 1, "acos": 1,
    "sign": 1, "min": 2, "max": 2, "atan2": 2,
}

#: What is known of each whitelisted function (and of ``/`` and ``**``):
#:
#: * ``"smooth"``: analytic wherever it is defined, defined everywhere;
#: * ``"lipschitz"``: continuous and piecewise smooth (globally Lipschitz);
#: * ``"domain"``: smooth on an open domain, possibly not Lipschitz or not
#:   real at its edge: ``log`` (x > 0), ``sqrt`` (x >= 0; not Lipschitz at
#:   0), ``asin``/``acos`` (``[-1, 1]``; not Lipschitz at +-1), ``tan`` (away
#:   from its poles), ``/`` (away from a zero denominator), ``**`` (integer
#:   powers are smooth, negative ones away from a zero base; non-integer powers
#:   need a base >= 0, variable exponents a base > 0);
#: * ``"discontinuous"``: jumps: ``sign`` at 0, ``atan2`` on its branch cut
#:   ``{y = 0, x <= 0}``.
#:
#: :func:`expression_problems` proves the domains on a box and, where
#: continuity is required, that no jump is met.
FUNCTION_CLASSES: dict[str, str] = {
    "sin": "smooth", "cos": "smooth", "exp": "smooth", "tanh": "smooth", "sinh": "smooth",
    "cosh": "smooth", "atan": "smooth",
    "abs": "lipschitz", "min": "lipschitz", "max": "lipschitz",
    "log": "domain", "sqrt": "domain", "asin": "domain", "acos": "domain", "tan": "domain",
    "/": "domain", "**": "domain",
    "sign": "discontinuous", "atan2": "discontinuous",
}


class ExpressionError(ValueError):
    """The text is not an accepted expression (message says why)."""


# --------------------------------------------------------------------------- nodes

# Precedence for printing: + - < * / < unary - < ** < atoms.
_PREC = {"+": 1, "-": 1, "*": 2, "/": 2, "neg": 3, "**": 4, "atom": 5}


def _wrap(node: "Node", needed: bool) -> str:
    t = node.to_text()
    return f"({t})" if needed else t


@dataclass(frozen=True)
class Node:
    def evaluate(self, env: Mapping[str, np.ndarray | float]):
        raise NotImplementedError

    def children(self) -> tuple["Node", ...]:
        return ()

    def interval(self, env: Mapping[str, "Interval"]) -> "Interval":
        """Outward-rounded enclosure over the boxes of ``env`` (sound where the expression is real)."""
        return self.interval_from(env, [c.interval(env) for c in self.children()])

    def interval_from(self, env: Mapping[str, "Interval"], args: Sequence["Interval"]) -> "Interval":
        """This node's enclosure from its children's enclosures ``args``."""
        raise NotImplementedError

    def to_sympy(self, symbols: Mapping[str, object]):
        raise NotImplementedError

    def to_text(self) -> str:
        """The expression as text (Python syntax; folded exponents as their value)."""
        raise NotImplementedError

    def precedence(self) -> int:
        return _PREC["atom"]

    def names(self) -> set[str]:
        out: set[str] = set()
        for c in self.children():
            out |= c.names()
        return out


def _const_text(v: float) -> str:
    if math.isfinite(v) and float(v).is_integer() and abs(v) < 1e16:
        return str(int(v))
    return repr(float(v))


@dataclass(frozen=True)
class Const(Node):
    value: float

    def evaluate(self, env):
        return self.value

    def to_casadi(self, symbols):
        return self.value

    def interval_from(self, env, args):
        return Interval.point(self.value)

    def to_sympy(self, symbols):
        import sympy as sp

        v = float(self.value)
        if not math.isfinite(v):
            return sp.Float(v)
        # The exact binary value: sympy arithmetic on it is then exact (Floats would round products).
        return sp.Integer(int(v)) if v.is_integer() else sp.Rational(*v.as_integer_ratio())

    def to_text(self):
        return _const_text(self.value)

    def precedence(self):
        return _PREC["neg"] if math.copysign(1.0, self.value) < 0 else _PREC["atom"]


@dataclass(frozen=True)
class NamedConst(Node):
    name: str

    def evaluate(self, env):
        return CONSTANTS[self.name]

    def to_casadi(self, symbols):
        return CONSTANTS[self.name]

    def interval_from(self, env, args):
        # math.pi and math.e are the doubles nearest pi and e: the true constants
        # lie within half an ulp, so one step each way encloses both the double
        # (which numpy uses) and the true value (which sympy uses).
        v = CONSTANTS[self.name]
        return Interval(np.nextafter(v, -np.inf), np.nextafter(v, np.inf))

    def to_sympy(self, symbols):
        import sympy as sp

        return sp.pi if self.name == "pi" else sp.E

    def to_text(self):
        return self.name


@dataclass(frozen=True)
class Var(Node):
    name: str

    def evaluate(self, env):
        return env[self.name]

    def to_casadi(self, symbols):
        return symbols[self.name]

    def interval_from(self, env, args):
        return env[self.name]

    def to_sympy(self, symbols):
        return symbols[self.name]

    def to_text(self):
        return self.name

    def names(self):
        return {self.name}


@dataclass(frozen=True)
class Neg(Node):
    a: Node

    def evaluate(self, env):
        return -self.a.evaluate(env)

    def children(self):
        return (self.a,)

    def to_casadi(self, symbols):
        return -self.a.to_casadi(symbols)

    def interval_from(self, env, args):
        return -args[0]

    def to_sympy(self, symbols):
        return -self.a.to_sympy(symbols)

    def to_text(self):
        return "-" + _wrap(self.a, self.a.precedence() < _PREC["neg"])

    def precedence(self):
        return _PREC["neg"]


_BIN_NUMPY = {
    "+": lambda a, b: a + b,
    "-": lambda a, b: a - b,
    "*": lambda a, b: a * b,
    "/": lambda a, b: a / b,
    "**": lambda a, b: np.power(a, b),
}


def _fold_exponent(node: Node) -> float:
    """The value of a constant exponent, in floats, exactly as :meth:`Node.evaluate` computes it."""
    try:
        with np.errstate(all="ignore"):
            v = float(node.evaluate({}))
    except (ArithmeticError, ValueError, TypeError):
        v = math.nan
    if not math.isfinite(v):
        raise ExpressionError(f"the exponent {node.to_text()} does not evaluate to a finite number")
    return v


@dataclass(frozen=True)
class Bin(Node):
    op: str
    a: Node
    b: Node

    def evaluate(self, env):
        return _BIN_NUMPY[self.op](self.a.evaluate(env), self.b.evaluate(env))

    def children(self):
        return (self.a, self.b)

    def to_casadi(self, symbols):
        a, b = self.a.to_casadi(symbols), self.b.to_casadi(symbols)
        if self.op == "+":
            return a + b
        if self.op == "-":
            return a - b
        if self.op == "*":
            return a * b
        if self.op == "/":
            return a / b
        return a**b

    def constant_exponent(self) -> float | None:
        """For ``**``: the exponent's value if it has no state names (folded or not), else ``None``."""
        if self.op != "**" or self.b.names():
            return None
        if isinstance(self.b, Const):
            return float(self.b.value)
        return _fold_exponent(self.b)

    def interval_from(self, env, args):
        x, y = args
        if self.op == "**":
            p = self.constant_exponent()
            if p is None:
                return x.f_pow(y)  # exp(y log x), x > 0
            return x.power(p)  # integer power, or real power on x >= 0
        return {"+": x.__add__, "-": x.__sub__, "*": x.__mul__, "/": x.__truediv__}[self.op](y)

    def to_sympy(self, symbols):
        a, b = self.a.to_sympy(symbols), self.b.to_sympy(symbols)
        if self.op == "+":
            return a + b
        if self.op == "-":
            return a - b
        if self.op == "*":
            return a * b
        if self.op == "/":
            return a / b
        return a**b

    def to_text(self):
        p = _PREC[self.op]
        if self.op == "**":  # right-associative, binds tighter than unary minus on its left
            return f"{_wrap(self.a, self.a.precedence() <= p)}**{_wrap(self.b, self.b.precedence() < _PREC['atom'])}"
        return f"{_wrap(self.a, self.a.precedence() < p)} {self.op} {_wrap(self.b, self.b.precedence() <= p)}"

    def precedence(self):
        return _PREC[self.op]


_FUNC_NUMPY = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log,
    "sqrt": np.sqrt, "abs": np.abs, "tanh": np.tanh, "sinh": np.sinh, "cosh": np.cosh,
    "atan": np.arctan, "asin": np.arcsin, "acos": np.arccos, "sign": np.sign,
    "min": np.minimum, "max": np.maximum, "atan2": np.arctan2,
}


@dataclass(frozen=True)
class Func(Node):
    name: str
    args: tuple[Node, ...]

    def evaluate(self, env):
        return _FUNC_NUMPY[self.name](*(a.evaluate(env) for a in self.args))

    def children(self):
        return tuple(self.args)

    def to_casadi(self, symbols):
        import casadi as ca

        table = {"sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "exp": ca.exp, "log": ca.log, "sqrt": ca.sqrt,
                 "abs": ca.fabs, "tanh": ca.tanh, "sinh": ca.sinh, "cosh": ca.cosh, "atan": ca.atan, "asin": ca.asin,
                 "acos": ca.acos, "sign": ca.sign, "min": ca.fmin, "max": ca.fmax, "atan2": ca.atan2}
        return table[self.name](*(a.to_casadi(symbols) for a in self.args))

    def interval_from(self, env, args):
        method = getattr(Interval, f"f_{self.name}", None)
        if method is None:
            raise ExpressionError(f"no interval extension for {self.name}()")
        return method(*args)

    def to_sympy(self, symbols):
        import sympy as sp

        table = {
            "sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "exp": sp.exp, "log": sp.log,
            "sqrt": sp.sqrt, "abs": sp.Abs, "tanh": sp.tanh, "sinh": sp.sinh, "cosh": sp.cosh,
            "atan": sp.atan, "asin": sp.asin, "acos": sp.acos, "sign": sp.sign,
            "min": sp.Min, "max": sp.Max, "atan2": sp.atan2,
        }
        return table[self.name](*(a.to_sympy(symbols) for a in self.args))

    def to_text(self):
        return f"{self.name}({', '.join(a.to_text() for a in self.args)})"


# --------------------------------------------------------------------------- parser


_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}


def _build(node: ast.AST, names: frozenset[str], depth: int, count: list[int]) -> Node:
    count[0] += 1
    if depth > MAX_DEPTH:
        raise ExpressionError(f"expression nested deeper than {MAX_DEPTH}")
    if count[0] > MAX_NODES:
        raise ExpressionError(f"expression longer than {MAX_NODES} terms")
    if isinstance(node, ast.Constant):
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ExpressionError(f"only numbers are allowed, not {type(v).__name__} {v!r}")
        return Const(_literal(v))
    if isinstance(node, ast.Name):
        if node.id.startswith("_"):
            raise ExpressionError(f"name {node.id!r} is not allowed")
        if node.id in names:
            return Var(node.id)
        if node.id in CONSTANTS:
            return NamedConst(node.id)
        allowed = sorted(names) + sorted(CONSTANTS)
        raise ExpressionError(f"unknown name {node.id!r} (allowed: {', '.join(allowed)})")
    if isinstance(node, ast.UnaryOp):
        if isinstance(node.op, ast.USub):
            return Neg(_build(node.operand, names, depth + 1, count))
        if isinstance(node.op, ast.UAdd):
            return _build(node.operand, names, depth + 1, count)
        raise ExpressionError(f"operator {type(node.op).__name__} is not allowed")
    if isinstance(node, ast.BinOp):
        op = _BINOPS.get(type(node.op))
        if op is None:
            raise ExpressionError(f"operator {type(node.op).__name__} is not allowed (use + - * / **)")
        left = _build(node.left, names, depth + 1, count)
        right = _build(node.right, names, depth + 1, count)
        if op == "**" and not right.names():
            # Fold a constant exponent: one double for every evaluation.
            right = Const(_fold_exponent(right))
        return Bin(op, left, right)
    if isinstance(node, ast.Call):
        if isinstance(node.func, ast.Attribute):
            raise ExpressionError(f"attribute calls such as .{node.func.attr}() are not allowed")
        if not isinstance(node.func, ast.Name):
            raise ExpressionError("only calls of the listed math functions are allowed")
        fname = node.func.id
        if fname not in FUNCTIONS:
            raise ExpressionError(f"function {fname!r} is not allowed (allowed: {', '.join(sorted(FUNCTIONS))})")
        if node.keywords:
            raise ExpressionError(f"{fname}() takes no keyword arguments")
        if len(node.args) != FUNCTIONS[fname] or any(isinstance(a, ast.Starred) for a in node.args):
            raise ExpressionError(f"{fname}() takes {FUNCTIONS[fname]} argument(s)")
        return Func(fname, tuple(_build(a, names, depth + 1, count) for a in node.args))
    kind = type(node).__name__
    raise ExpressionError(f"{kind} is not allowed in an expression")


def _literal(v: int | float) -> float:
    """A numeric literal as a finite double, or :class:`ExpressionError` (no arithmetic on a huge int)."""
    try:
        f = float(v)
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        what = f"an integer of {len(str(abs(v)))} digits" if isinstance(v, int) else "a number literal"
        raise ExpressionError(f"{what} is out of range (beyond the largest double, 1.8e308)")
    return f


def parse(text: str | int | float, names: Sequence[str] = ()) -> Node:
    """Parse ``text`` into a checked expression tree.

    Parameters
    ----------
    text : the expression, or a plain number.
    names : variable names the expression may use (state names).

    Raises
    ------
    ExpressionError
        One line naming what is not allowed.
    """
    if isinstance(text, bool):
        raise ExpressionError(f"expected a number or an expression, got {text!r}")
    bad = [n for n in names if not is_identifier(n)]
    if bad:
        raise ExpressionError(f"{bad[0]!r} is not a valid variable name (letters, digits, _; starting with a letter)")
    if isinstance(text, (int, float)):
        return Const(_literal(text))
    if not isinstance(text, str):
        raise ExpressionError(f"expected a number or an expression, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression longer than {MAX_LENGTH} characters")
    if not text.strip():
        raise ExpressionError("empty expression")
    if not text.isascii():
        ch = next(c for c in text if not c.isascii())
        raise ExpressionError(f"only ASCII characters are allowed in an expression, not {ch!r}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"cannot parse {text!r}: {exc.msg}") from None
    except (ValueError, RecursionError, MemoryError):
        raise ExpressionError(f"cannot parse {text!r}") from None
    try:
        return _build(tree.body, frozenset(names), 0, [0])
    except RecursionError:
        raise ExpressionError("expression nested too deeply") from None


def evaluate_number(text: str | int | float) -> float:
    """A number given as a constant expression (``pi/6``); finite, or :class:`ExpressionError`."""
    node = parse(text, ())
    try:
        with np.errstate(all="raise"):
            value = float(node.evaluate({}))
    except (FloatingPointError, OverflowError, ZeroDivisionError, ValueError):
        raise ExpressionError(f"{text!r} does not evaluate to a finite number") from None
    if not math.isfinite(value):
        raise ExpressionError(f"{text!r} does not evaluate to a finite number")
    return value


@dataclass(frozen=True)
class StateFunction:
    """A scalar function of the state vector, from a checked expression.

    Picklable (plain node dataclasses), so Monte Carlo workers can receive it.
    """

    node: Node
    names: tuple[str, ...]
    text: str = ""

    def __call__(self, x: np.ndarray):
        x = np.asarray(x, dtype=float)
        env = {n: x[..., i] for i, n in enumerate(self.names)}
        with np.errstate(all="ignore"):
            v = self.node.evaluate(env)
        return np.broadcast_to(v, x.shape[:-1]) if x.ndim > 1 else float(v)

    def interval(self, lo: np.ndarray, hi: np.ndarray) -> Interval:
        """Outward-rounded enclosure over boxes ``[lo, hi]`` (shape ``(..., d)``).

        Sound where the expression is real: for every point of a box at which
        the expression has a real value, that value lies in the box's
        interval, assuming IEEE binary64 with round to nearest and numpy's
        elementary functions within 4 ulps (``certificates.interval_arithmetic``).
        Whether the expression is real (and continuous) on a box is proven by
        :func:`expression_problems`.
        """
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        env = {n: Interval(lo[..., i], hi[..., i]) for i, n in enumerate(self.names)}
        with np.errstate(all="ignore"):
            return self.node.interval(env)

    def to_sympy(self, symbols: Mapping[str, object]):
        return self.node.to_sympy(symbols)

    def to_casadi(self, symbols: Mapping[str, object]):
        return self.node.to_casadi(symbols)


def state_function(text: str, names: Sequence[str]) -> StateFunction:
    return StateFunction(parse(text, names), tuple(names), str(text))


# --------------------------------------------------------------------------- domains and continuity

#: At most this many cells in the grid of :func:`expression_problems` (64 x 64 in 2-D).
MAX_CHECK_CELLS = 4096


def default_check_cells(d: int, budget: int = MAX_CHECK_CELLS) -> int:
    """The largest equal count of cells per axis with at most ``budget`` cells in ``d`` dimensions."""
    k = 1
    while (k + 1) ** d <= budget:
        k += 1
    return k


def _any(mask) -> bool:
    return bool(np.any(mask))


def _contains_zero(iv: Interval):
    return (iv.lo <= 0.0) & (iv.hi >= 0.0)


def _check_func(node: "Func", args: Sequence[Interval], need_continuous: bool) -> str | None:
    t = node.to_text()
    name = node.name
    if name == "log" and _any(args[0].lo <= 0.0):
        return f"{t}: the argument may be <= 0 on X"
    if name == "sqrt" and _any(args[0].lo < 0.0):
        return f"{t}: the argument may be < 0 on X"
    if name in ("asin", "acos") and _any((args[0].lo < -1.0) | (args[0].hi > 1.0)):
        return f"{t}: the argument may leave [-1, 1] on X"
    if name == "tan" and _any(args[0].tan_may_have_pole()):
        return f"{t}: the argument may reach a pole pi/2 + k pi on X"
    if need_continuous and name == "sign" and _any(_contains_zero(args[0])):
        return f"{t}: sign jumps at 0 and its argument may be 0 on X; f and g must be continuous"
    if need_continuous and name == "atan2" and _any(args[0].atan2_may_meet_cut(args[1])):
        return (
            f"{t}: its branch cut (y = 0, x <= 0) may meet X, where it jumps by 2 pi; "
            "f and g must be continuous"
        )
    return None


def _check_bin(node: "Bin", args: Sequence[Interval]) -> str | None:
    t = node.to_text()
    x, y = args
    if node.op == "/" and _any(_contains_zero(y)):
        return f"{t}: the denominator {node.b.to_text()} may be 0 on X"
    if node.op != "**":
        return None
    p = node.constant_exponent()
    if p is None:
        if _any(x.lo <= 0.0):
            return f"{t}: a variable exponent means exp(y log x), defined for a base > 0, and the base may be <= 0 on X"
        return None
    if p.is_integer():
        if p < 0 and _any(_contains_zero(x)):
            return f"{t}: a negative power has a pole at 0, and the base may be 0 on X"
        return None
    if p > 0 and _any(x.lo < 0.0):
        return f"{t}: a non-integer power needs a base >= 0, and the base may be < 0 on X"
    if p < 0 and _any(x.lo <= 0.0):
        return f"{t}: a negative non-integer power needs a base > 0, and the base may be <= 0 on X"
    return None


def expression_problems(
    node: Node,
    names: Sequence[str],
    lo,
    hi,
    need_continuous: bool,
    cells_per_dim: int | Sequence[int] | None = None,
    max_magnitude: float | None = None,
) -> list[str]:
    """What is not proven about ``node`` on the box ``X = [lo, hi]``; empty = proven.

    Proven by interval arithmetic on a regular grid of cells of ``X``
    (:func:`certificates.interval_arithmetic.grid_cells`; by default the
    largest equal count per axis with at most :data:`MAX_CHECK_CELLS` cells,
    64 x 64 in 2-D): on every cell

    * every ``log`` argument is > 0, every ``sqrt`` argument >= 0, every
      ``asin``/``acos`` argument in ``[-1, 1]``; no ``tan`` argument may reach
      a pole; no denominator (``/`` or a negative integer power) may be 0; a
      non-integer power has a base >= 0 (> 0 for a negative exponent) and a
      variable exponent ``x**y`` a base > 0;
    * with ``need_continuous`` (``f`` and ``g``; not ``h``, which may jump,
      e.g. Coulomb friction): every ``sign`` argument excludes 0, and for
      every ``atan2(y, x)`` the enclosure of ``y`` excludes 0 or that of
      ``x`` is > 0 (the branch cut ``{y = 0, x <= 0}`` is not met);
    * finally the enclosure of the whole expression is finite (no overflow)
      and, with ``max_magnitude``, within ``[-max_magnitude, max_magnitude]``.

    Continuity on each closed cell gives continuity on ``X`` (finitely many
    closed cells cover it).  Enclosures overestimate, so a problem reads
    "may": it may be an artefact of the cell size.

    Parameters
    ----------
    node : a parsed expression (:func:`parse`).
    names : the variable names, in the order of ``lo`` and ``hi``.
    lo, hi : the box, shape ``(len(names),)``.
    need_continuous : also prove that no discontinuity is met.
    cells_per_dim : cells per axis (an int or one per axis).
    max_magnitude : optional bound of ``|value|`` on X (the config uses 1e12).

    Returns
    -------
    One short message per offending sub-expression and kind, in the order met.
    """
    names = tuple(names)
    lo, hi = check_box(lo, hi, len(names), "entries (one per name)")
    missing = node.names() - set(names)
    if missing:
        raise ValueError(f"expression uses names without a box: {sorted(missing)}")
    counts = default_check_cells(len(names)) if cells_per_dim is None else cells_per_dim
    clo, chi = grid_cells(lo, hi, counts) if names else (np.zeros((1, 0)), np.zeros((1, 0)))
    env = {n: Interval(clo[:, i], chi[:, i]) for i, n in enumerate(names)}
    problems: dict[str, None] = {}
    memo: dict[int, Interval] = {}

    def enclose(n: Node) -> Interval:
        hit = memo.get(id(n))
        if hit is not None:
            return hit
        args = [enclose(c) for c in n.children()]
        with np.errstate(all="ignore"):
            iv = n.interval_from(env, args)
            msg = None
            if isinstance(n, Func):
                msg = _check_func(n, args, need_continuous)
            elif isinstance(n, Bin):
                msg = _check_bin(n, args)
        if msg is not None:
            problems.setdefault(msg, None)
        memo[id(n)] = iv
        return iv

    root = enclose(node)
    if not problems and not (_all_finite(root.lo) and _all_finite(root.hi)):
        problems.setdefault(f"{node.to_text()}: the value may be infinite on X (overflow)", None)
    elif not problems and max_magnitude is not None and (
        _any(root.lo < -max_magnitude) or _any(root.hi > max_magnitude)
    ):
        problems.setdefault(f"{node.to_text()}: the value may exceed {max_magnitude:g} in magnitude on X", None)
    return list(problems)


def _all_finite(a) -> bool:
    return bool(np.all(np.isfinite(a)))


def _check_classes() -> None:
    expected = set(FUNCTIONS) | {"/", "**"}
    if set(FUNCTION_CLASSES) != expected or not set(FUNCTION_CLASSES.values()) <= {
        "smooth", "lipschitz", "domain", "discontinuous"
    }:
        raise AssertionError("FUNCTION_CLASSES must classify every whitelisted function, / and **")
    if set(_FUNC_NUMPY) != set(FUNCTIONS):
        raise AssertionError("every whitelisted function needs a numpy evaluation")
    missing = [n for n in FUNCTIONS if not hasattr(Interval, f"f_{n}")]
    if missing:
        raise AssertionError(f"no interval extension for {missing}")


_check_classes()
