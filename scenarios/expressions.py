"""Safe arithmetic expressions of time ``t`` for scenario files.

A scenario file is data and must not run code, so reference trajectories and disturbances
(e.g. ``"3*cos(0.1*t)"``, paper eq. 34) are parsed with :mod:`ast` into a small tree of numpy
operations; nothing is ever handed to ``eval``/``exec``. The grammar is deliberately tiny:

* numbers, the variable ``t`` and the constant ``pi``;
* binary ``+ - * / **``, unary ``+ -`` and parentheses;
* calls of ``sin cos tan exp log sqrt abs step`` (one argument) and ``min max``
  (two or more arguments, elementwise); ``step(u)`` is 1 where ``u >= 0`` and 0 elsewhere.

Every other construct (attributes, subscripts, other names, keywords, lambdas, comparisons,
strings, ...) raises :class:`ExpressionError` naming the offending element and the source.
Evaluation is vectorized: ``expr(t)`` accepts a float or a numpy array of times.
"""

from __future__ import annotations

import ast
import math
import numbers
from collections.abc import Callable
from functools import reduce
from typing import Any

import numpy as np

__all__ = ["ALLOWED_NAMES", "Expression", "ExpressionError", "parse_expression"]

_Value = Any  # float or np.ndarray
_Fn = Callable[[np.ndarray], _Value]


class ExpressionError(ValueError):
    """An expression is malformed or uses something outside the allowed grammar."""


def _step(u: _Value) -> _Value:
    """Heaviside step: 1 where ``u >= 0``, else 0."""
    return np.where(np.asarray(u) >= 0.0, 1.0, 0.0)


_UNARY_FUNCS: dict[str, Callable[[_Value], _Value]] = {
    "sin": np.sin,
    "cos": np.cos,
    "tan": np.tan,
    "exp": np.exp,
    "log": np.log,
    "sqrt": np.sqrt,
    "abs": np.abs,
    "step": _step,
}
_VARIADIC_FUNCS: dict[str, Callable[[_Value, _Value], _Value]] = {
    "min": np.minimum,
    "max": np.maximum,
}
_CONSTANTS = {"pi": math.pi}
_VARIABLE = "t"

#: Every name an expression may use (variable, constant, functions).
ALLOWED_NAMES: tuple[str, ...] = (
    _VARIABLE,
    *_CONSTANTS,
    "sin",
    "cos",
    "tan",
    "exp",
    "log",
    "sqrt",
    "abs",
    "min",
    "max",
    "step",
)
_ALLOWED_HINT = (
    "allowed: " + ", ".join(ALLOWED_NAMES) + ", numbers, + - * / **, unary + -, parentheses"
)

_BINOPS: dict[type[ast.operator], Callable[[_Value, _Value], _Value]] = {
    ast.Add: np.add,
    ast.Sub: np.subtract,
    ast.Mult: np.multiply,
    ast.Div: np.divide,
    ast.Pow: np.power,
}
_UNOPS: dict[type[ast.unaryop], Callable[[_Value], _Value]] = {
    ast.UAdd: np.positive,
    ast.USub: np.negative,
}
_OPERATOR_SYMBOLS: dict[type, str] = {
    ast.FloorDiv: "//",
    ast.Mod: "%",
    ast.MatMult: "@",
    ast.LShift: "<<",
    ast.RShift: ">>",
    ast.BitOr: "|",
    ast.BitXor: "^",
    ast.BitAnd: "&",
    ast.Not: "not",
    ast.Invert: "~",
}
_NODE_NAMES: dict[type, str] = {
    ast.Attribute: "attribute access",
    ast.Subscript: "subscript",
    ast.Slice: "slice",
    ast.Lambda: "lambda",
    ast.Compare: "comparison",
    ast.BoolOp: "boolean operator",
    ast.IfExp: "conditional expression",
    ast.NamedExpr: "assignment expression",
    ast.List: "list",
    ast.Tuple: "tuple",
    ast.Dict: "dict",
    ast.Set: "set",
    ast.ListComp: "comprehension",
    ast.SetComp: "comprehension",
    ast.DictComp: "comprehension",
    ast.GeneratorExp: "generator expression",
    ast.JoinedStr: "f-string",
    ast.FormattedValue: "f-string",
    ast.Starred: "starred argument",
    ast.Await: "await",
    ast.Yield: "yield",
    ast.YieldFrom: "yield",
}

_MAX_TEXT_LENGTH = 10_000
_MAX_DEPTH = 100  # nesting levels of the syntax tree (bounds recursion when evaluating)


class Expression:
    """A parsed, callable expression of time ``t``.

    ``expr(t)`` returns a float for a scalar ``t`` and an array of ``t``'s shape for an array
    (a constant expression is broadcast). Build instances with :func:`parse_expression`.
    Two expressions are equal when their texts are equal; they pickle by their text.
    """

    __slots__ = ("_text", "_fn", "_source", "_constant")

    def __init__(self, text: str, fn: _Fn, source: str, constant: bool) -> None:
        self._text = text
        self._fn = fn
        self._source = source
        self._constant = constant

    @property
    def text(self) -> str:
        """The expression as written (whitespace-stripped)."""
        return self._text

    @property
    def source(self) -> str:
        """Where the expression came from (used in error messages)."""
        return self._source

    @property
    def is_constant(self) -> bool:
        """True when the expression does not depend on ``t``."""
        return self._constant

    def __call__(self, t: float | np.ndarray) -> float | np.ndarray:
        """Evaluate at time(s) ``t`` (float or array); invalid operations give nan/inf."""
        t_arr = np.asarray(t, dtype=float)
        with np.errstate(all="ignore"):
            value = np.asarray(self._fn(t_arr), dtype=float)
        if t_arr.ndim == 0:
            return float(value)
        return np.broadcast_to(value, t_arr.shape).copy()

    def derivative(self, t: float | np.ndarray, h: float = 1e-4) -> float | np.ndarray:
        """d/dt by central difference with step ``h``.

        Where the central difference is not finite (e.g. ``sqrt(t)`` at ``t = 0``), a forward
        and then a backward difference is used instead.
        """
        if not h > 0.0:
            raise ValueError(f"derivative step h must be > 0, got {h!r}")
        t_arr = np.asarray(t, dtype=float)
        if self._constant:
            return 0.0 if t_arr.ndim == 0 else np.zeros(t_arr.shape)
        with np.errstate(all="ignore"):
            f_plus = np.asarray(self(t_arr + h))
            f_minus = np.asarray(self(t_arr - h))
            d = (f_plus - f_minus) / (2.0 * h)
            bad = ~np.isfinite(d)
            if np.any(bad):
                f_0 = np.asarray(self(t_arr))
                d = np.where(bad, (f_plus - f_0) / h, d)
                bad = ~np.isfinite(d)
                d = np.where(bad, (f_0 - f_minus) / h, d)
        if t_arr.ndim == 0:
            return float(d)
        return np.asarray(d, dtype=float)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Expression):
            return NotImplemented
        return self._text == other._text

    def __hash__(self) -> int:
        return hash(self._text)

    def __repr__(self) -> str:
        return f"Expression({self._text!r})"

    def __str__(self) -> str:
        return self._text

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return (_rebuild, (self._text, self._source))


def _rebuild(text: str, source: str) -> Expression:
    """Unpickling helper: re-parse the text."""
    return parse_expression(text, source=source)


class _Compiler:
    """Turns a checked AST into nested numpy closures."""

    def __init__(self, text: str, source: str) -> None:
        self.text = text
        self.source = source
        self.uses_t = False
        self.depth = 0

    def error(self, message: str) -> ExpressionError:
        return ExpressionError(f"{self.source}: {message}")

    def not_allowed(self, what: str) -> ExpressionError:
        return self.error(f"{what} is not allowed ({_ALLOWED_HINT})")

    def segment(self, node: ast.AST) -> str:
        seg = ast.get_source_segment(self.text, node)
        if seg is None:
            try:
                seg = ast.unparse(node)
            except Exception:  # pragma: no cover - unparse of a parsed node should not fail
                seg = type(node).__name__
        if len(seg) > 60:
            seg = seg[:57] + "..."
        return seg

    def build(self, node: ast.AST) -> _Fn:
        self.depth += 1
        if self.depth > _MAX_DEPTH:
            raise self.error(f"expression is nested too deeply (more than {_MAX_DEPTH} levels)")
        try:
            return self._compile(node)
        finally:
            self.depth -= 1

    def _compile(self, node: ast.AST) -> _Fn:
        if isinstance(node, ast.Constant):
            return self._constant(node)
        if isinstance(node, ast.Name):
            return self._name(node)
        if isinstance(node, ast.BinOp):
            op = _BINOPS.get(type(node.op))
            if op is None:
                self._bad_operator(node.op)
            left = self.build(node.left)
            right = self.build(node.right)
            return lambda t: op(left(t), right(t))
        if isinstance(node, ast.UnaryOp):
            uop = _UNOPS.get(type(node.op))
            if uop is None:
                self._bad_operator(node.op)
            operand = self.build(node.operand)
            return lambda t: uop(operand(t))
        if isinstance(node, ast.Call):
            return self._call(node)
        what = _NODE_NAMES.get(type(node), type(node).__name__)
        raise self.not_allowed(f"{what} {self.segment(node)!r}")

    def _bad_operator(self, op: ast.AST) -> None:
        symbol = _OPERATOR_SYMBOLS.get(type(op), type(op).__name__)
        hint = " (use ** for powers)" if isinstance(op, ast.BitXor) else ""
        raise self.not_allowed(f"operator {symbol!r}{hint}")

    def _constant(self, node: ast.Constant) -> _Fn:
        value = node.value
        if isinstance(value, bool) or not isinstance(value, int | float):
            kind = "string" if isinstance(value, str) else type(value).__name__
            raise self.not_allowed(f"{kind} constant {self.segment(node)!r}")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise self.error(f"number {self.segment(node)!r} is not finite")
        return lambda t: number

    def _name(self, node: ast.Name) -> _Fn:
        name = node.id
        if name == _VARIABLE:
            self.uses_t = True
            return lambda t: t
        if name in _CONSTANTS:
            value = _CONSTANTS[name]
            return lambda t: value
        if name in _UNARY_FUNCS or name in _VARIADIC_FUNCS:
            raise self.error(f"function {name!r} must be called, e.g. {name}(t)")
        raise self.not_allowed(f"name {name!r}")

    def _call(self, node: ast.Call) -> _Fn:
        func = node.func
        if not isinstance(func, ast.Name):
            # e.g. os.system(...) or (lambda: 1)(): report the callee itself.
            self.build(func)
            raise self.not_allowed(f"call of {self.segment(func)!r}")
        name = func.id
        if name not in _UNARY_FUNCS and name not in _VARIADIC_FUNCS:
            if name == _VARIABLE or name in _CONSTANTS:
                raise self.error(f"{name!r} is not a function ({_ALLOWED_HINT})")
            raise self.not_allowed(f"name {name!r}")
        if node.keywords:
            kw = node.keywords[0]
            label = f"{kw.arg}=..." if kw.arg is not None else "**..."
            raise self.not_allowed(f"keyword argument {label!r} in {name}()")
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                raise self.not_allowed(f"starred argument {self.segment(arg)!r}")
        args = [self.build(arg) for arg in node.args]
        if name in _UNARY_FUNCS:
            if len(args) != 1:
                raise self.error(f"{name}() takes exactly 1 argument, got {len(args)}")
            fn = _UNARY_FUNCS[name]
            (arg_fn,) = args
            return lambda t: fn(arg_fn(t))
        if len(args) < 2:
            raise self.error(f"{name}() takes 2 or more arguments, got {len(args)}")
        op2 = _VARIADIC_FUNCS[name]
        return lambda t: reduce(op2, [a(t) for a in args])


def parse_expression(text: str | int | float, *, source: str = "expression") -> Expression:
    """Parse ``text`` (a string, or a number) into a callable :class:`Expression` of ``t``.

    ``source`` (e.g. ``"lemniscate.toml: reference.x"``) prefixes every error message.
    Raises :class:`ExpressionError` for syntax errors and for anything outside the grammar.
    """
    if isinstance(text, bool) or isinstance(text, np.bool_):
        raise ExpressionError(f"{source}: expected an expression (string or number), got a boolean")
    if isinstance(text, numbers.Integral):
        text = str(int(text))
    elif isinstance(text, numbers.Real):
        if not math.isfinite(float(text)):
            raise ExpressionError(f"{source}: number {float(text)!r} is not finite")
        text = repr(float(text))
    elif not isinstance(text, str):
        raise ExpressionError(
            f"{source}: expected an expression (string or number), got {type(text).__name__}"
        )
    stripped = text.strip()
    if not stripped:
        raise ExpressionError(f"{source}: empty expression")
    if len(stripped) > _MAX_TEXT_LENGTH:
        raise ExpressionError(
            f"{source}: expression is too long ({len(stripped)} > {_MAX_TEXT_LENGTH} characters)"
        )
    try:
        tree = ast.parse(stripped, mode="eval")
    except SyntaxError as exc:
        where = f" at column {exc.offset}" if exc.offset else ""
        raise ExpressionError(
            f"{source}: invalid syntax{where} in {stripped!r}: {exc.msg}"
        ) from None
    except (RecursionError, MemoryError):
        raise ExpressionError(f"{source}: expression is nested too deeply") from None
    except ValueError as exc:
        raise ExpressionError(f"{source}: cannot parse expression: {exc}") from None
    compiler = _Compiler(stripped, source)
    fn = compiler.build(tree.body)
    return Expression(stripped, fn, source, constant=not compiler.uses_t)
