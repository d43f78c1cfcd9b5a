"""The lane step's instruction order (call rounds): a permutation of the algorithm that respects
every dependency, puts no call behind another call of its own round, and computes the same
numbers, checked by evaluating the reordered instructions with numpy against CasADi."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from workbench.simulation.lanes.codegen import CALL_OPS, lane_step_source
from workbench.simulation.lanes.schedule import call_rounds, instructions

_NUMPY = {
    ca.OP_ADD: np.add,
    ca.OP_SUB: np.subtract,
    ca.OP_MUL: np.multiply,
    ca.OP_DIV: np.divide,
    ca.OP_NEG: np.negative,
    ca.OP_SQ: np.square,
    ca.OP_TWICE: lambda a: 2 * a,
    ca.OP_EXP: np.exp,
    ca.OP_LOG: np.log,
    ca.OP_SIN: np.sin,
    ca.OP_COS: np.cos,
    ca.OP_ATAN: np.arctan,
    ca.OP_SQRT: np.sqrt,
    ca.OP_FABS: np.abs,
    ca.OP_SIGN: np.sign,
    ca.OP_LT: lambda a, b: float(a < b),
    ca.OP_NOT: lambda a: float(not a),
    ca.OP_EQ: lambda a, b: float(a == b),
    ca.OP_IF_ELSE_ZERO: lambda a, b: np.where(a != 0, b, 0.0),
    ca.OP_POW: np.power,
}


def _graph(seed: int) -> ca.Function:
    """A random expression graph over 3 inputs: arithmetic, shared subexpressions and chains of calls."""
    rng = np.random.default_rng(seed)
    x = ca.SX.sym("x", 3)
    pool = [x[0], x[1], x[2]]
    unary = [ca.exp, ca.sin, ca.cos, ca.atan, lambda a: ca.log(1 + a * a), ca.fabs, ca.sign, lambda a: ca.sqrt(1 + a * a)]
    binary = [
        lambda a, b: a + b,
        lambda a, b: a * b,
        lambda a, b: a - 0.5 * b,
        lambda a, b: a / (2 + b * b),
        lambda a, b: ca.if_else(a < b, a, b),
    ]
    for _ in range(60):
        if rng.random() < 0.4:
            pool.append(unary[rng.integers(len(unary))](pool[rng.integers(len(pool))]) * 0.5)
        else:
            a, b = (pool[i] for i in rng.integers(len(pool), size=2))
            pool.append(binary[rng.integers(len(binary))](a, b))
    outs = [pool[i] for i in rng.choice(len(pool), size=5, replace=False)]
    return ca.Function("g", [x], [ca.cse(ca.vertcat(*outs)), pool[-1]])


def _evaluate(f: ca.Function, order, x: np.ndarray) -> list[np.ndarray]:
    """The instructions ``order`` of ``f`` run one by one with numpy (the lane C's statements, in Python)."""
    value: dict[int, float] = {}
    out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
    for ins in order:
        if ins.op == ca.OP_INPUT:
            value[ins.k] = x[f.instruction_input(ins.k)[1]]
        elif ins.op == ca.OP_CONST:
            value[ins.k] = f.instruction_constant(ins.k)
        elif ins.op == ca.OP_OUTPUT:
            o, nz = f.instruction_output(ins.k)
            out[o][nz] = value[ins.operands[0]]
        else:
            value[ins.k] = _NUMPY[ins.op](*(value[j] for j in ins.operands))
    return out


@pytest.mark.parametrize("seed", range(6))
def test_call_rounds_respect_dependencies_and_compute_the_same_numbers(seed):
    f = _graph(seed)
    algorithm = instructions(f)
    order = call_rounds(algorithm, CALL_OPS)
    assert sorted(i.k for i in order) == list(range(f.n_instructions()))
    position = {ins.k: n for n, ins in enumerate(order)}
    assert all(position[j] < position[ins.k] for ins in order for j in ins.operands)
    x = np.array([0.3, -1.2, 0.7])
    for ours, casadi in zip(_evaluate(f, order, x), f(x)):
        np.testing.assert_allclose(ours, np.asarray(casadi).ravel(), rtol=1e-13, atol=1e-15)


def _call_depths(order) -> dict[int, int]:
    depth: dict[int, int] = {}
    for ins in sorted(order, key=lambda i: i.k):
        d = max((depth[j] for j in ins.operands), default=0)
        depth[ins.k] = d + 1 if ins.op in CALL_OPS else d
    return depth


@pytest.mark.parametrize("seed", range(6))
def test_the_calls_of_a_round_stand_together_and_none_waits_on_another(seed):
    order = call_rounds(instructions(_graph(seed)), CALL_OPS)
    depth = _call_depths(order)
    blocks: list[list[int]] = []  # maximal runs of consecutive calls
    for ins, previous in zip(order, [None, *order]):
        if ins.op in CALL_OPS:
            if previous is None or previous.op not in CALL_OPS:
                blocks.append([])
            blocks[-1].append(ins.k)
    assert [sorted({depth[k] for k in b}) for b in blocks] == [[d] for d in range(1, max(depth.values()) + 1)]


def test_the_emitted_c_follows_the_rounds():
    x = ca.SX.sym("x")
    source = lane_step_source(ca.Function("f", [x], [ca.exp(ca.sin(x) + 1), ca.cos(x)]))
    calls = [line.strip() for line in source.splitlines() if "wb_" in line and "(" in line and "static" not in line]
    assert [c.split("=")[1].split("(")[0] for c in calls] == ["wb_sin", "wb_cos", "wb_exp"]
