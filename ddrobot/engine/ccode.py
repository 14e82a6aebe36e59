"""CasADi SX functions printed as straight-line C99.

CasADi's own generator (``casadi.CodeGenerator``) writes a calling convention of pointer tables
(``arg[i]``, ``res[i]``, work vectors, a null test on every input read) and unused parameters that
``gcc -Wextra -Werror`` rejects. The export promises a file clean under ``-std=c99 -pedantic
-Wall -Wextra -Werror``, so this module prints the function's own instruction list (CasADi's
public ``instruction_*`` API: one operation per instruction on numbered work registers) as one
``static`` C function per CasADi function with plain array arguments::

    static void ddr_plant_rhs(const ddr_real *t, const ddr_real *y, ..., ddr_real *dy)

Every operation is printed as written (no reassociation, no fused multiply-add when compiled with
``-ffp-contract=off``), so the C code gives the bits of the same arithmetic in numba.
"""

from __future__ import annotations

import math

import casadi as ca

__all__ = ["c_function"]

_BINARY = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/", ca.OP_LT: "<",
           ca.OP_LE: "<=", ca.OP_EQ: "==", ca.OP_NE: "!=", ca.OP_AND: "&&", ca.OP_OR: "||"}  # fmt: skip
_CALLS = {ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_TANH: "tanh", ca.OP_SQRT: "sqrt", ca.OP_FABS: "fabs",
          ca.OP_FMIN: "fmin", ca.OP_FMAX: "fmax", ca.OP_EXP: "exp", ca.OP_TAN: "tan"}  # fmt: skip
_FORMS = {ca.OP_NEG: "-{0}", ca.OP_SQ: "{0} * {0}", ca.OP_TWICE: "{0} + {0}", ca.OP_INV: "{one} / {0}",
          ca.OP_NOT: "!{0}", ca.OP_IF_ELSE_ZERO: "{0} ? {1} : {zero}", ca.OP_ASSIGN: "{0}"}  # fmt: skip
_SINGLE = {"sin": "sinf", "cos": "cosf", "tanh": "tanhf", "sqrt": "sqrtf", "fabs": "fabsf", "fmin": "fminf",
           "fmax": "fmaxf", "exp": "expf", "tan": "tanf"}  # fmt: skip


def _literal(x: float, single: bool) -> str:
    if math.isinf(x):
        return "INFINITY" if x > 0 else "(-INFINITY)"
    if math.isnan(x):
        return "NAN"
    text = repr(float(x))
    if "e" not in text and "." not in text and "inf" not in text:
        text += ".0"
    text += "f" if single else ""
    return f"({text})" if text.startswith("-") else text


def c_function(function: ca.Function, doc: str, single: bool = False, static: bool = True) -> str:
    """C99 source of an SX ``function`` named as it is, its inputs ``const ddr_real *`` and its
    outputs ``ddr_real *`` arrays in the order and with the names CasADi gives them (dense,
    column-major: vectors in their own order). ``single``: ``float`` library calls."""
    if not function.is_a("SXFunction"):
        raise TypeError(f"{function.name()}: only SX functions are printed")
    ins = [f"const ddr_real *{function.name_in(i)}" for i in range(function.n_in())]
    outs = [f"ddr_real *{function.name_out(i)}" for i in range(function.n_out())]
    for i in range(function.n_in()):
        if not function.sparsity_in(i).is_dense():
            raise ValueError(f"{function.name()}: input {function.name_in(i)} is not dense")
    name_in = [function.name_in(i) for i in range(function.n_in())]
    name_out = [function.name_out(i) for i in range(function.n_out())]
    out_rows = [function.sparsity_out(i).row() for i in range(function.n_out())]
    calls = _SINGLE if single else {v: v for v in _SINGLE}
    body: list[str] = []
    written: set[tuple[int, int]] = set()
    for j in range(function.n_instructions()):
        op = function.instruction_id(j)
        arg = function.instruction_input(j)
        res = function.instruction_output(j)
        if op == ca.OP_INPUT:
            body.append(f"a{res[0]} = {name_in[arg[0]]}[{arg[1]}];")
        elif op == ca.OP_OUTPUT:
            row = out_rows[res[0]][res[1]]
            body.append(f"{name_out[res[0]]}[{row}] = a{arg[0]};")
            written.add((res[0], row))
        elif op == ca.OP_CONST:
            body.append(f"a{res[0]} = {_literal(function.instruction_constant(j), single)};")
        elif op in _BINARY:
            body.append(f"a{res[0]} = a{arg[0]} {_BINARY[op]} a{arg[1]};")
        elif op in _CALLS:
            name = calls[_CALLS[op]]
            operands = ", ".join(f"a{a}" for a in arg[: 2 if op in (ca.OP_FMIN, ca.OP_FMAX) else 1])
            body.append(f"a{res[0]} = {name}({operands});")
        elif op in _FORMS:
            operands = [f"a{a}" for a in arg]
            text = _FORMS[op].format(*operands, one=_literal(1.0, single), zero=_literal(0.0, single))
            body.append(f"a{res[0]} = {text};")
        else:
            raise ValueError(f"{function.name()}: CasADi operation {op} has no C form here")
    for i in range(function.n_out()):  # structural zeros of an output
        size = function.numel_out(i)
        for row in range(size):
            if (i, row) not in written:
                body.append(f"{name_out[i]}[{row}] = {_literal(0.0, single)};")
    registers = function.sz_w()
    decl = [f"    ddr_real {', '.join(f'a{r}' for r in range(registers))};"] if registers else []
    unused = [f"    (void){name};" for name in name_in if f"{name}[" not in "\n".join(body)]
    signature = ",\n    ".join(ins + outs)
    head = f"{'static ' if static else ''}void {function.name()}(\n    {signature})"
    return "\n".join([f"/* {doc} */", head, "{", *decl, *unused, *(f"    {line}" for line in body), "}", ""])
