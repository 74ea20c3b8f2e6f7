"""``policy_kwargs`` of a hyperparameter file read as data, never run as code.

rl-baselines3-zoo writes ``policy_kwargs`` as a Python expression (``"dict(net_arch=[64, 64],
activation_fn=nn.ReLU)"``) and evaluates it. Evaluated, a string in a YAML file, a sweep's ``base.hp`` or ``--hp``
runs any code its author wrote. Here the string is parsed with :func:`ast.parse` and only these forms are taken:
numbers, strings, booleans, ``None``; lists, tuples and dicts of them; ``dict(key=value, ...)``; and an
activation function named from :data:`ACTIVATIONS`, as ``nn.ReLU``, ``torch.nn.ReLU`` or the string ``"ReLU"``
(under ``activation_fn``). Anything else (a call, an attribute, a name, an operator) is refused with a
``ValueError`` naming the expression and what is allowed.

Own code rather than a library: the zoo itself uses ``eval``; :func:`ast.literal_eval` refuses ``dict(...)`` and
``nn.ReLU``, which the zoo's files use.
"""

from __future__ import annotations

import ast

__all__ = ["ACTIVATIONS", "parse_policy_kwargs", "resolve_activation"]

#: activation functions of ``torch.nn`` a ``policy_kwargs`` may name
ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid", "Softplus", "SELU", "Mish", "Identity")
_ALLOWED = ("numbers, strings, True/False/None, lists, tuples, dicts, dict(key=value, ...) and the activations "
            f"nn.<A> / torch.nn.<A> for A in {ACTIVATIONS}")


def resolve_activation(name: str):
    """``torch.nn.<name>`` for a name in :data:`ACTIVATIONS`; ``ValueError`` naming it otherwise."""
    if not isinstance(name, str) or name not in ACTIVATIONS:
        raise ValueError(f"policy_kwargs activation_fn must be one of {ACTIVATIONS}, got {name!r}")
    import torch

    return getattr(torch.nn, name)


def _activation_name(node: ast.AST) -> str | None:
    """``"ReLU"`` for ``nn.ReLU`` or ``torch.nn.ReLU``, else None."""
    if not isinstance(node, ast.Attribute):
        return None
    base = node.value
    if isinstance(base, ast.Name) and base.id == "nn":
        return node.attr
    if isinstance(base, ast.Attribute) and base.attr == "nn" and isinstance(base.value, ast.Name) \
            and base.value.id == "torch":
        return node.attr
    return None


def _value(node: ast.AST, text: str):
    if isinstance(node, ast.Constant) and (node.value is None or isinstance(node.value, (bool, int, float, str))):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant) \
            and isinstance(node.operand.value, (int, float)) and not isinstance(node.operand.value, bool):
        return -node.operand.value
    if isinstance(node, ast.List):
        return [_value(e, text) for e in node.elts]
    if isinstance(node, ast.Tuple):
        return tuple(_value(e, text) for e in node.elts)
    if isinstance(node, ast.Dict) and all(k is not None for k in node.keys):
        return {_value(k, text): _value(v, text) for k, v in zip(node.keys, node.values)}
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args \
            and all(k.arg is not None for k in node.keywords):
        return {k.arg: _value(k.value, text) for k in node.keywords}
    name = _activation_name(node)
    if name is not None:
        return resolve_activation(name)
    raise ValueError(f"policy_kwargs {text!r}: {ast.unparse(node)!r} is not allowed; allowed: {_ALLOWED}")


def parse_policy_kwargs(value) -> dict:
    """``policy_kwargs`` as a dict: a dict (its ``activation_fn`` string resolved) or a string of the module
    docstring's forms; ``ValueError`` naming the value otherwise."""
    if isinstance(value, str):
        try:
            tree = ast.parse(value.strip(), mode="eval")
        except SyntaxError as err:
            raise ValueError(f"policy_kwargs {value!r} is not an expression ({err.msg}); allowed: {_ALLOWED}") \
                from None
        value = _value(tree.body, value)
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise ValueError(f"policy_kwargs must be a mapping of names to values, got policy_kwargs={value!r}")
    out = dict(value)
    if isinstance(out.get("activation_fn"), str):
        out["activation_fn"] = resolve_activation(out["activation_fn"])
    return out
