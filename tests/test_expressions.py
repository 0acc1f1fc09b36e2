"""The safe expression parser of scenario files (scenarios/expressions.py)."""

from __future__ import annotations

import ast
import pickle
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from scenarios.expressions import ALLOWED_NAMES, Expression, ExpressionError, parse_expression

T = np.linspace(0.0, 160.0, 1601)


def test_eq34_eq35_match_numpy_scalar_and_array():
    cases = {
        "3*cos(0.1*t)": lambda t: 3 * np.cos(0.1 * t),
        "sin(0.2*t)": lambda t: np.sin(0.2 * t),
        "pi/2*sin(0.1*t)": lambda t: np.pi / 2 * np.sin(0.1 * t),
        "3*cos(0.1*t) - 2": lambda t: 3 * np.cos(0.1 * t) - 2,
        "0.2*cos(0.01*t) + 0.035*sin(0.05*t)": lambda t: (
            0.2 * np.cos(0.01 * t) + 0.035 * np.sin(0.05 * t)
        ),
        "exp(-t/10) * sqrt(t) + log(1 + t) - tan(0.001*t)": lambda t: (
            np.exp(-t / 10) * np.sqrt(t) + np.log(1 + t) - np.tan(0.001 * t)
        ),
        "abs(t - 80) ** 0.5 * -1": lambda t: np.abs(t - 80) ** 0.5 * -1,
        "-t**2 + +t": lambda t: -(t**2) + t,
        "2**-1 * t / 4": lambda t: 2**-1 * t / 4,
    }
    for text, ref in cases.items():
        expr = parse_expression(text, source="test")
        assert expr.text == text
        np.testing.assert_allclose(expr(T), ref(T), rtol=1e-14, atol=1e-14)
        value = expr(12.5)
        assert isinstance(value, float)
        assert value == pytest.approx(float(ref(np.float64(12.5))), rel=1e-14, abs=1e-14)


def test_shapes_and_constant_broadcast():
    const = parse_expression("2*pi", source="c")
    assert const.is_constant
    assert const(3.0) == pytest.approx(2 * np.pi)
    out = const(np.zeros((4, 2)))
    assert out.shape == (4, 2) and np.all(out == 2 * np.pi)
    lin = parse_expression("t", source="c")
    assert not lin.is_constant
    assert lin([1, 2, 3]).tolist() == [1.0, 2.0, 3.0]
    assert isinstance(lin(np.float64(1.0)), float)


def test_numbers_as_input():
    assert parse_expression(2.5, source="n")(np.arange(3)).tolist() == [2.5] * 3
    assert parse_expression(3, source="n").text == "3"
    assert parse_expression(np.float64(0.25), source="n")(1.0) == 0.25
    with pytest.raises(ExpressionError, match="n: .*boolean"):
        parse_expression(True, source="n")
    with pytest.raises(ExpressionError, match="not finite"):
        parse_expression(float("inf"), source="n")


def test_step_semantics():
    step = parse_expression("step(t - 5)", source="s")
    assert step(5.0) == 1.0
    assert step(4.999999) == 0.0
    assert step(np.array([0.0, 5.0, 6.0])).tolist() == [0.0, 1.0, 1.0]
    assert parse_expression("step(0)", source="s")(1.0) == 1.0
    assert parse_expression("step(-1e-300)", source="s")(1.0) == 0.0
    pulse = parse_expression("0.1*(step(t-10) - step(t-20))", source="s")
    np.testing.assert_allclose(pulse(T), 0.1 * ((T >= 10) & (T < 20)))


def test_min_max_elementwise():
    np.testing.assert_array_equal(parse_expression("min(t, 3)", source="m")(T), np.minimum(T, 3))
    np.testing.assert_array_equal(
        parse_expression("max(t - 100, 0, 50 - t)", source="m")(T),
        np.maximum(np.maximum(T - 100, 0), 50 - T),
    )
    assert parse_expression("max(1, 2, 3, 0.5)", source="m")(0.0) == 3.0
    for text in ("min(t)", "max()"):
        with pytest.raises(ExpressionError, match="2 or more arguments"):
            parse_expression(text, source="m")
    with pytest.raises(ExpressionError, match=r"exactly 1 argument, got 2"):
        parse_expression("sin(t, 2)", source="m")


def test_invalid_arithmetic_gives_nan_or_inf_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert parse_expression("1/t", source="d")(0.0) == np.inf
        assert np.isnan(parse_expression("log(t)", source="d")(-1.0))
        start = time.perf_counter()
        assert parse_expression("10**10**10", source="d")(0.0) == np.inf
        assert time.perf_counter() - start < 0.5


def test_derivative():
    expr = parse_expression("3*cos(0.1*t)", source="d")
    np.testing.assert_allclose(expr.derivative(T), -0.3 * np.sin(0.1 * T), atol=1e-8)
    assert isinstance(expr.derivative(1.0), float)
    assert expr.derivative(1.0, h=1e-3) == pytest.approx(-0.3 * np.sin(0.1), abs=1e-8)
    assert parse_expression("4", source="d").derivative(np.ones(3)).tolist() == [0.0] * 3
    # Central difference is not finite at t = 0 for sqrt(t): falls back to a one-sided one.
    assert np.isfinite(parse_expression("sqrt(t)", source="d").derivative(0.0))
    with pytest.raises(ValueError):
        expr.derivative(1.0, h=0.0)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("__import__('os')", "name '__import__'"),
        ("__import__('os').system('true')", "attribute access"),
        ("t.__class__", "attribute access 't.__class__'"),
        ("().__class__.__bases__", "attribute access"),
        ("foo", "name 'foo'"),
        ("open('x')", "name 'open'"),
        ("__builtins__", "name '__builtins__'"),
        ("e", "name 'e'"),
        ("sin(x=t)", "keyword argument"),
        ("sin(**{})", "keyword argument"),
        ("sin(*[t])", "starred argument"),
        ("lambda: 1", "lambda"),
        ("(lambda: 1)()", "lambda"),
        ("t < 1", "comparison"),
        ("t and 1", "boolean operator"),
        ("1 if t else 2", "conditional expression"),
        ("'abc'", "string constant"),
        ("b'abc'", "bytes constant"),
        ("None", "constant"),
        ("True", "bool constant"),
        ("1j", "complex constant"),
        ("[1, 2][0]", "subscript"),
        ("[t]", "list"),
        ("(t, 1)", "tuple"),
        ("{1: 2}", "dict"),
        ("[x for x in t]", "comprehension"),
        ("f'{t}'", "f-string"),
        ("(x := 1)", "assignment expression"),
        ("t // 2", "operator '//'"),
        ("t % 2", "operator '%'"),
        ("t ^ 2", "use ** for powers"),
        ("t & 1", "operator '&'"),
        ("not t", "operator 'not'"),
        ("~t", "operator '~'"),
        ("sin", "must be called"),
        ("pi(2)", "'pi' is not a function"),
        ("t(2)", "'t' is not a function"),
        ("sin(t)(2)", "call of 'sin(t)'"),
        ("1e999", "not finite"),
        ("", "empty expression"),
        ("   ", "empty expression"),
        ("3*", "invalid syntax"),
        ("import os", "invalid syntax"),
        ("t = 1", "invalid syntax"),
        ("-" * 150 + "t", "nested too deeply"),
        ("+".join(["1"] * 4000), "nested too deeply"),
        ("(" * 250 + "t" + ")" * 250, "invalid syntax"),
        ("t" * 20000, "too long"),
    ],
)
def test_rejected(text, fragment):
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, source="lemniscate.toml: reference.x")
    message = str(info.value)
    assert message.startswith("lemniscate.toml: reference.x: ")
    assert fragment in message
    assert "\n" not in message


def test_not_allowed_message_lists_grammar():
    with pytest.raises(ExpressionError) as info:
        parse_expression("__import__('os')", source="lemniscate.toml: reference.x")
    assert str(info.value).startswith(
        "lemniscate.toml: reference.x: name '__import__' is not allowed (allowed: t, pi, sin, cos"
    )
    for name in ALLOWED_NAMES:
        assert name in str(info.value)


def test_whitespace_and_multiline_text():
    assert parse_expression("  t + 1 ", source="w").text == "t + 1"
    assert parse_expression("(t\n + 1)", source="w")(1.0) == 2.0


def test_equality_hash_pickle():
    a = parse_expression("3*cos(0.1*t)", source="a")
    b = parse_expression(" 3*cos(0.1*t)", source="b")
    assert a == b and hash(a) == hash(b)
    assert a != parse_expression("3*cos(0.1*t) + 0", source="a")
    c = pickle.loads(pickle.dumps(a))
    assert isinstance(c, Expression) and c == a
    np.testing.assert_array_equal(c(T), a(T))
    assert "3*cos(0.1*t)" in repr(a) and str(a) == "3*cos(0.1*t)"


def test_module_never_calls_eval_exec_compile():
    source = Path(__import__("scenarios.expressions").expressions.__file__).read_text()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            assert node.func.id not in {"eval", "exec", "compile", "__import__"}
