"""Column expressions for logs as vehicles record them: ``u = thrust_cmd_N * R33 / 0.6`` (a control in physical
units turned into the model's), ``airborne == 1 and z_m > 0.047`` (a row condition).

An expression is parsed with Python's grammar but only numbers, column names, arithmetic (+ - * / ** %),
comparisons, ``and``/``or``/``not``, parentheses and the functions in ``FUNCTIONS`` are allowed; it is
evaluated on whole columns with NumPy. Anything else is a ``ReachsafeError`` naming the expression. Column names
are written as the vehicle logs them: dotted (``stateEstimate.z``, ``pwm.m1_pwm``: a Crazyflie's ``group.name``,
PX4's ``topic.field``), or in backticks where they hold anything else (`` `motor 1 [rpm]` ``).
"""

import ast
import difflib
import operator
import re

import numpy as np

from reachsafe.errors import ReachsafeError, shown

FUNCTIONS = {"abs": np.abs, "sqrt": np.sqrt, "exp": np.exp, "log": np.log, "sin": np.sin, "cos": np.cos,
             "tan": np.tan, "clip": np.clip, "minimum": np.minimum, "maximum": np.maximum}
_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
           ast.Pow: operator.pow, ast.Mod: operator.mod}
_COMPARE = {ast.Lt: operator.lt, ast.LtE: operator.le, ast.Gt: operator.gt, ast.GtE: operator.ge,
            ast.Eq: operator.eq, ast.NotEq: operator.ne}


QUOTED = re.compile(r"`([^`]+)`")
DOTTED = re.compile(r"(?<![\w.])[A-Za-z_]\w*(?:\.(?!__)[A-Za-z_]\w*)+(?![\w(])")


def _aliases(text: str) -> tuple[str, dict]:
    """``text`` with every quoted or dotted column name replaced by an identifier, and identifier -> name."""
    aliases = {}

    def alias(name: str) -> str:
        key = next((k for k, v in aliases.items() if v == name), f"_column_{len(aliases)}")
        aliases[key] = name
        return key
    text = QUOTED.sub(lambda m: alias(m.group(1)), text)
    return DOTTED.sub(lambda m: alias(m.group(0)), text), aliases


class Expression:
    """A parsed column expression. ``names`` are the columns it reads; ``evaluate(columns)`` returns an array
    with one value per row.

    Examples
    --------
    >>> import numpy as np
    >>> from reachsafe.identification.expressions import Expression
    >>> e = Expression("(pwm.m1_pwm + `m 2`) / 2 / 65535")
    >>> e.names, e.evaluate({"pwm.m1_pwm": np.array([65535.0]), "m 2": np.array([0.0])}).tolist()
    (['pwm.m1_pwm', 'm 2'], [0.5])
    """

    def __init__(self, text: str, what: str = "expression"):
        self.text, self.what = text, what
        source, self._alias = _aliases(text.strip())
        try:
            tree = ast.parse(source, mode="eval")
        except SyntaxError:
            raise ReachsafeError(f"{what} {shown(text)} does not parse") from None
        self._tree = tree.body
        self.names = []
        for node in ast.walk(self._tree):
            name = self._alias.get(node.id, node.id) if isinstance(node, ast.Name) else None
            if name is not None and name not in FUNCTIONS and name not in self.names:
                self.names.append(name)
        self._check(self._tree)

    def _check(self, node) -> None:
        allowed = (ast.BinOp, ast.UnaryOp, ast.BoolOp, ast.Compare, ast.Name, ast.Constant, ast.Call)
        if not isinstance(node, allowed):
            raise ReachsafeError(f"{self.what} {shown(self.text)}: {type(node).__name__} is not allowed (numbers, "
                                 "column names, arithmetic, comparisons, and/or/not and "
                                 f"{', '.join(FUNCTIONS)})")
        if isinstance(node, ast.Constant) and not isinstance(node.value, (int, float)) or \
                isinstance(node, ast.Constant) and isinstance(node.value, bool):
            raise ReachsafeError(f"{self.what} {shown(self.text)}: {node.value!r} is not a number")
        if isinstance(node, ast.BinOp) and type(node.op) not in _BINARY or \
                isinstance(node, ast.Compare) and any(type(op) not in _COMPARE for op in node.ops) or \
                isinstance(node, ast.UnaryOp) and not isinstance(node.op, (ast.USub, ast.UAdd, ast.Not)):
            raise ReachsafeError(f"{self.what} {shown(self.text)}: an operator that is not allowed")
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS or node.keywords:
                raise ReachsafeError(f"{self.what} {shown(self.text)}: only the functions {', '.join(FUNCTIONS)} "
                                     "may be called, with positional arguments")
            for arg in node.args:
                self._check(arg)
            return
        for child in ast.iter_child_nodes(node):
            if not isinstance(child, (ast.operator, ast.cmpop, ast.boolop, ast.unaryop, ast.expr_context)):
                self._check(child)

    def evaluate(self, columns: dict, source: str = "the log") -> np.ndarray:
        missing = [name for name in self.names if name not in columns]
        if missing:
            close = difflib.get_close_matches(missing[0], list(columns), n=3, cutoff=0.6)
            hint = f"did you mean {', '.join(close)}?" if close else f"it has {shown(sorted(columns), 120)}"
            raise ReachsafeError(f"{source}: {self.what} {shown(self.text)} names column(s) {missing} that the "
                                 f"log does not have; {hint}")
        n = len(next(iter(columns.values())))
        with np.errstate(all="ignore"):
            value = np.asarray(self._eval(self._tree, columns), dtype=float)
        return np.broadcast_to(value, (n,)).copy()

    def _eval(self, node, columns):
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return np.asarray(columns[self._alias.get(node.id, node.id)], float)
        if isinstance(node, ast.BinOp):
            return _BINARY[type(node.op)](self._eval(node.left, columns), self._eval(node.right, columns))
        if isinstance(node, ast.UnaryOp):
            value = self._eval(node.operand, columns)
            return np.logical_not(value) if isinstance(node.op, ast.Not) else \
                (-value if isinstance(node.op, ast.USub) else value)
        if isinstance(node, ast.BoolOp):
            values = [np.asarray(self._eval(v, columns), bool) for v in node.values]
            combine = np.logical_and if isinstance(node.op, ast.And) else np.logical_or
            out = values[0]
            for v in values[1:]:
                out = combine(out, v)
            return out
        if isinstance(node, ast.Compare):
            left, out = self._eval(node.left, columns), True
            for op, right_node in zip(node.ops, node.comparators):
                right = self._eval(right_node, columns)
                out = np.logical_and(out, _COMPARE[type(op)](left, right))
                left = right
            return out
        return FUNCTIONS[node.func.id](*(self._eval(a, columns) for a in node.args))


def assignment(text: str, what: str) -> tuple[str, Expression]:
    """``NAME = EXPRESSION`` (``--control "u = thrust_cmd_N / 0.6"``) as (name, expression)."""
    name, sep, expression = text.partition("=")
    name = name.strip()
    if not sep or not name.isidentifier() or not expression.strip() or expression.lstrip().startswith("="):
        raise ReachsafeError(f"{what} expects NAME = EXPRESSION, e.g. \"u = thrust_cmd_N * R33 / 0.6\", "
                             f"got {shown(text)}")
    return name, Expression(expression, f"{what} {name}")
