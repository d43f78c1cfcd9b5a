"""The order the lane step's instructions are emitted in: library calls grouped by call depth.

Every vector-math call is a barrier for the register allocator (the vector function ABI saves no
vector register), and a call whose argument waits on the call before it runs at that call's
latency.  So the step is emitted in rounds: the arithmetic a round of calls needs, then those calls
back to back (independent of each other, so the CPU overlaps them), then the next round.  Only the
order changes: every operation is the same IEEE operation on the same operands, so the results are
the same bits (see docs/performance.md, "SIMD lanes").
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

_LEAVES = (ca.OP_INPUT, ca.OP_CONST)


@dataclass(frozen=True)
class Instruction:
    """Instruction ``k`` of a CasADi SX function, its operands named by the instructions that computed them."""

    k: int
    op: int
    operands: tuple[int, ...]


def instructions(f: ca.Function) -> list[Instruction]:
    """The algorithm of ``f`` with each operand the index of the instruction that last wrote its work slot.

    >>> x = ca.SX.sym("x")
    >>> [i.operands for i in instructions(ca.Function("f", [x], [ca.exp(x) * x]))]
    [(), (0,), (1, 0), (2,)]
    """
    written: dict[int, int] = {}
    out = []
    for k in range(f.n_instructions()):
        op, ins = f.instruction_id(k), f.instruction_input(k)
        if op in _LEAVES:
            operands: tuple[int, ...] = ()
        elif op == ca.OP_OUTPUT:
            operands = (written[ins[0]],)
        else:
            operands = tuple(written[i] for i in ins if i >= 0)
        out.append(Instruction(k, op, operands))
        if op != ca.OP_OUTPUT:
            written[f.instruction_output(k)[0]] = k
    return out


def call_rounds(algorithm: list[Instruction], calls: frozenset[int]) -> list[Instruction]:
    """``algorithm`` reordered: round r is the arithmetic at call depth r (the most operations of
    ``calls``, the library calls, on any path to it), then the calls of depth r + 1; within a round
    the original order.  A topological order, as the original is.

    >>> x = ca.SX.sym("x")
    >>> f = ca.Function("f", [x], [ca.exp(ca.sin(x) + 1), ca.cos(x)])
    >>> [i.k for i in instructions(f)]  # x, sin, 1, +, exp, out, cos, out
    [0, 1, 2, 3, 4, 5, 6, 7]
    >>> [i.k for i in call_rounds(instructions(f), frozenset({ca.OP_SIN, ca.OP_COS, ca.OP_EXP}))]  # sin and cos side by side, then exp
    [0, 2, 1, 6, 3, 7, 4, 5]
    """
    depth: dict[int, int] = {}  # by instruction k
    for ins in algorithm:
        d = max((depth[j] for j in ins.operands), default=0)
        depth[ins.k] = d + 1 if ins.op in calls else d
    # a call of depth d runs in round d - 1, after that round's arithmetic
    rounds = [depth[ins.k] - 1 if ins.op in calls else depth[ins.k] for ins in algorithm]
    order: list[Instruction] = []
    for r in range(max(rounds, default=-1) + 1):
        order += [ins for ins, at in zip(algorithm, rounds) if at == r and ins.op not in calls]
        order += [ins for ins, at in zip(algorithm, rounds) if at == r and ins.op in calls]
    return order
