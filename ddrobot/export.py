"""The servo controller as C99 for a drive (``ddrobot export``), and the same code in the loop.

:func:`generate` writes ``ddr_servo.h`` and ``ddr_servo.c`` for one resolved scenario: a state
struct, :c:func:`ddr_servo_init` (from the first encoder reading, as ``ServoController.reset``) and
:c:func:`ddr_servo_step` (one servo tick, as ``ServoController.step``). The port is the compiled
servo of :mod:`ddrobot.kernels` (``servo_step``), in the same order of operations:

- the combined estimator system and the disturbance observer step ``[Ad Bd; Cd Dd]`` on
  ``[x, u]`` as ``_lti_step`` does, their coefficients written out as constants (exact zeros
  skipped, as the kernel skips them);
- M̂(θ) and ĥ(θ, θ̇) + ĝ(θ) of the controller's model are *traced* from the kernel's own RNEA
  and CRBA (``_mass_and_bias_at`` on the :class:`~ddrobot.kernels.Tree` of the Pinocchio model):
  the kernel module's source runs once in Python on symbols for θ and θ̇, every operation on a
  constant folded (adding 0, multiplying by 0 or 1 change no bit), every other one written as one
  C statement. Nothing is hand-written per robot.
- the PD law, the DOB's correction, the torque limit and the re-solved v of a clipped torque as
  ``servo_step``, the computation-delay alignment as ``ServoController.step``.

Numbers are written with ``repr(float)`` (17 significant digits), so in double precision the C
code gives the kernel's bits (``-ffp-contract=off``; to 1e-12 N m of ``ServoController.step``,
which sums in another order). ``precision="single"`` writes the same code on ``float``.

:func:`compile_servo` builds the generated code with the system C compiler through cffi (API mode,
``-O2``, cached by the code's hash) and :class:`CServo` closes the plant loop with it
(``controller.implementation = "c"`` or ``"c-single"``, docs/export.md).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import math
import os
import re
import shutil
import sys
import sysconfig
import tempfile
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ddrobot.errors import InputError

__all__ = [
    "IMPLEMENTATIONS",
    "CServo",
    "ExportedServo",
    "c_servo",
    "compile_servo",
    "generate",
    "step_cost",
    "write_export",
]

IMPLEMENTATIONS = ("python", "c", "c-single")  # controller.implementation
PRECISIONS = ("double", "single")
CFLAGS = ("-O2", "-std=c99", "-ffp-contract=off")
ESTIMATE_FIELDS = ("raw", "filtered", "observed", "synthetic", "notch")


# ----------------------------------------------------------------------------------------------
# tracing the kernels' M̂ and ĥ + ĝ into straight-line C


class _Trace:
    """Statements of one traced computation: ``const ddr_real tK = …;`` with common
    subexpressions shared (the same operation on the same operands gives the same bits)."""

    def __init__(self, lit: Any) -> None:
        self.lit = lit
        self.lines: list[tuple[str, str, tuple[str, ...]]] = []  # name, expression, operands
        self.memo: dict[tuple, _Sym] = {}
        self.negated: dict[str, _Sym] = {}  # name of −x → x

    def operand(self, x: Any) -> str:
        if isinstance(x, _Sym):
            return x.name
        text = self.lit(float(x))
        return f"({text})" if text.startswith("-") else text

    def emit(self, op: str, *args: Any) -> _Sym:
        key = (op, *((a.name, 0) if isinstance(a, _Sym) else (float(a), 1) for a in args))
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        ops = tuple(self.operand(a) for a in args)
        if op in ("cos", "sin"):
            expr = f"DDR_{op.upper()}({ops[0]})"
        elif op == "neg":
            expr = f"-{ops[0]}"
        else:
            expr = f"{ops[0]} {op} {ops[1]}"
        sym = _Sym(self, f"t{len(self.lines)}")
        self.lines.append((sym.name, expr, tuple(a.name for a in args if isinstance(a, _Sym))))
        self.memo[key] = sym
        return sym


def _const(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


class _Sym:
    """A value known only at run time (a C variable) in the traced kernels."""

    __slots__ = ("name", "trace")

    def __init__(self, trace: _Trace | None, name: str) -> None:
        self.trace, self.name = trace, name

    def __add__(self, other: Any) -> Any:
        return _add(self, other)

    def __radd__(self, other: Any) -> Any:
        return _add(other, self)

    def __sub__(self, other: Any) -> Any:
        return _sub(self, other)

    def __rsub__(self, other: Any) -> Any:
        return _sub(other, self)

    def __mul__(self, other: Any) -> Any:
        return _mul(self, other)

    def __rmul__(self, other: Any) -> Any:
        return _mul(other, self)

    def __neg__(self) -> Any:
        trace = _TRACE[0]
        if self.name in trace.negated:
            return trace.negated[self.name]  # −(−x) = x
        out = trace.emit("neg", self)
        trace.negated[out.name] = self
        return out


_TRACE: list[_Trace] = []  # the trace being recorded


def _add(a: Any, b: Any) -> Any:
    if _const(a) and _const(b):
        return float(a) + float(b)
    if _const(a) and a == 0.0:
        return b
    if _const(b) and b == 0.0:
        return a
    return _TRACE[0].emit("+", a, b)


def _sub(a: Any, b: Any) -> Any:
    if _const(a) and _const(b):
        return float(a) - float(b)
    if _const(b) and b == 0.0:
        return a
    if _const(a) and a == 0.0:
        return -b
    return _TRACE[0].emit("-", a, b)


def _mul(a: Any, b: Any) -> Any:
    if _const(a) and _const(b):
        return float(a) * float(b)
    for x, y in ((a, b), (b, a)):
        if _const(x):
            if x == 0.0:
                return 0.0  # 0 · finite θ, θ̇
            if x == 1.0:
                return y
            if x == -1.0:
                return -y
    return _TRACE[0].emit("*", a, b)


class _NumpyShim(types.SimpleNamespace):
    """``np`` of the traced kernel source: cos and sin of symbols become C calls."""

    def __getattr__(self, name: str) -> Any:
        return getattr(np, name)

    @staticmethod
    def cos(x: Any) -> Any:
        return math.cos(x) if _const(x) else _TRACE[0].emit("cos", x)

    @staticmethod
    def sin(x: Any) -> Any:
        return math.sin(x) if _const(x) else _TRACE[0].emit("sin", x)


def _plain_kernels() -> dict[str, Any]:
    """The namespace of :mod:`ddrobot.kernels`' source run without numba (its functions plain
    Python, so they take symbols)."""
    from ddrobot import kernels

    fake = types.ModuleType("numba")
    fake.njit = lambda *a, **k: a[0] if a and callable(a[0]) else (lambda f: f)  # type: ignore[attr-defined]
    code = compile(inspect.getsource(kernels), kernels.__file__ or "kernels.py", "exec")
    namespace: dict[str, Any] = {"__name__": "ddrobot._kernels_traced"}
    saved = sys.modules.get("numba")
    sys.modules["numba"] = fake
    try:
        exec(code, namespace)  # noqa: S102 - the package's own module source
    finally:
        if saved is not None:
            sys.modules["numba"] = saved
        else:
            del sys.modules["numba"]
    namespace["np"] = _NumpyShim()
    return namespace


def _trace_model(tree: Any, lit: Any) -> tuple[list[str], list[list[Any]], list[Any]]:
    """C statements computing M̂ (n, n) and ĥ + ĝ (n) from ``th[i]``, ``dth[i]``: the
    kernel's ``_mass_and_bias_at`` traced on the tree's constants; dead statements dropped."""
    ns = _plain_kernels()
    obj = ns["Tree"](
        tree.links, tree.bodies.astype(object), tree.motor.astype(object), tree.gravity.astype(object)
    )
    n, nb_ = tree.motor.shape[0], tree.links.shape[0]
    trace = _Trace(lit)
    _TRACE[:] = [trace]
    try:
        theta = np.array([_Sym(trace, f"th[{i}]") for i in range(n)], dtype=object)
        dtheta = np.array([_Sym(trace, f"dth[{i}]") for i in range(n)], dtype=object)
        m_out = np.full((n, n), 0.0, dtype=object)
        h_out = np.full(n, 0.0, dtype=object)
        body = np.full((nb_, ns["_WORK_COLUMNS"]), 0.0, dtype=object)
        column = np.full((nb_, 21), 0.0, dtype=object)
        vec = np.full((4 + n, n), 0.0, dtype=object)
        ns["_mass_and_bias_at"](obj, theta, 0, dtheta, 0, True, m_out, h_out, body, column, vec)
    finally:
        _TRACE.clear()
    used: set[str] = set()
    stack = [x.name for x in (*m_out.ravel(), *h_out) if isinstance(x, _Sym)]
    deps = {name: operands for name, _, operands in trace.lines}
    while stack:
        name = stack.pop()
        if name in used or name not in deps:
            continue
        used.add(name)
        stack.extend(deps[name])
    lines = [f"    const ddr_real {name} = {expr};" for name, expr, _ in trace.lines if name in used]
    return lines, [[trace.operand(x) for x in row] for row in m_out], [trace.operand(x) for x in h_out]


# ----------------------------------------------------------------------------------------------
# the generated files


@dataclass(frozen=True)
class ExportedServo:
    """The generated files (name → text) and what the loop needs to call them."""

    files: dict[str, str]
    cdef: str
    n: int
    precision: str
    digest: str


def _literal(precision: str) -> Any:
    suffix = "f" if precision == "single" else ""

    def lit(x: float) -> str:
        if math.isinf(x):
            return "INFINITY" if x > 0 else "(-INFINITY)"
        text = repr(float(x))
        if "e" not in text and "." not in text:
            text += ".0"
        return text + suffix

    return lit


def _lti_function(name: str, system: np.ndarray, nx: int, lit: Any, doc: str) -> str:
    """C of one ``_lti_step`` channel: outputs from [x, u] (nonzero coefficients only, summed in
    ascending column order), then x ← its new value."""
    rows, cols = system.shape
    lines = [f"/* {doc} */", f"static void {name}(ddr_real b[{cols}], ddr_real y[{rows - nx}])", "{"]
    for r in range(rows):
        terms = [f"{lit(system[r, k])} * b[{k}]" for k in range(cols) if system[r, k] != 0.0]
        lines.append(f"    const ddr_real o{r} = {' + '.join(terms) if terms else lit(0.0)};")
    lines += [f"    b[{r}] = o{r};" for r in range(nx)]
    lines += [f"    y[{r - nx}] = o{r};" for r in range(nx, rows)]
    lines.append("}")
    return "\n".join(lines)


def _per_motor(value: Any, n: int) -> list[float]:
    return [float(x) for x in np.broadcast_to(np.asarray(value, dtype=float), (n,))]


def _c_array(name: str, values: list[float], lit: Any) -> str:
    return f"static const ddr_real {name}[{len(values)}] = {{{', '.join(lit(v) for v in values)}}};"


def generate(scenario: dict[str, Any], precision: str, servo: Any) -> ExportedServo:
    """``ddr_servo.h``, ``ddr_servo.c`` and ``README.md`` of a resolved scenario's servo
    (``ddrobot.simulation.build_servo`` of it: the caller builds it, so export needs no simulation).

    Raises InputError for an unknown precision or a controller model the compiled kernels cannot
    evaluate (:class:`~ddrobot.fast_dynamics.UnsupportedModel`).
    """
    from ddrobot.fast_dynamics import tree_of
    from ddrobot.fast_loop import servo_kernel

    if precision not in PRECISIONS:
        raise InputError(f"--precision: {precision!r} is not allowed; use one of {', '.join(PRECISIONS)}")
    model = servo.motion.dynamics
    n = model.nq
    tree_of(model)  # checked against Pinocchio; UnsupportedModel (an InputError) names the joint
    sk = servo_kernel(servo, n)
    est, dob = servo.estimator, servo.motion.dob
    nx, ny = est.discrete.nx, est.discrete.ny
    select = int(est._select)
    has_notch = est.notch is not None
    delay = int(servo.delay_samples)
    c = scenario["controller"]
    rate = float(c["rate_hz"])
    lit = _literal(precision)
    real = "float" if precision == "single" else "double"
    model_lines, m_expr, h_expr = _trace_model(sk.tree, lit)

    limits = _per_motor(np.inf if servo.motion.torque_limit is None else servo.motion.torque_limit, n)
    limited = any(math.isfinite(x) for x in limits)
    kinds = list(model.joint_kinds)
    units = ["m" if k == "prismatic" else "rad" for k in kinds]
    efforts = ["N" if k == "prismatic" else "N m" for k in kinds]
    est_channels = sk.estimator.shape[0]
    gain0 = est.discrete.equilibrium(np.ones(max(est_channels, 1)), 0.0).buffer[:, :nx]  # x per unit θ0

    # ---- header
    fields = [("raw", "backward difference of the encoder position"),
              ("filtered", "low-pass F of raw (the conventional feedback)"),
              ("observed", "state observer velocity x2"),
              ("synthetic", "x2 + F (raw - x2), the model-correction feedback")]  # fmt: skip
    if has_notch:
        fields.append(("notch", "F of the notch-filtered raw"))
    fields.append(("feedback", f"the fed-back one ({c['feedback']})"))
    motors = "\n".join(
        f" *   motor {i}: {model.motor_names[i]} ({kinds[i]}): position in {units[i]}, rate in "
        f"{units[i]}/s, command in {efforts[i]}, limit {limits[i]:g} {efforts[i]}"
        for i in range(n)
    )
    state_lines = [
        f"    ddr_real est[{n}][{nx + 2}];   /* estimator buffer per motor: {nx} states, then θ, v_seen */",
    ]
    if dob is not None:
        state_lines.append(
            f"    ddr_real dob[{n}][3];   /* disturbance observer: 1 state, then the inputs θ̇s, v_seen */"
        )
    state_lines.append(f"    ddr_real v_prev[{n}];   /* v of the last tick (unit-inertia acceleration) */")
    if delay > 0:
        state_lines += [
            f"    ddr_real in_flight[{delay}][{n}];   /* v of the last {delay} ticks, oldest at head */",
            "    int head;",
        ]
    state_lines += [
        f"    ddr_real {name}[{n}];   /* {doc}, {'/'.join(sorted(set(units)))}/s */" for name, doc in fields
    ]
    state_lines += [
        f"    ddr_real v[{n}];   /* unit-inertia acceleration of the applied torque, /s² */",
        f"    ddr_real d_hat[{n}];   /* disturbance estimate, /s² (0 without a DOB) */",
        f"    ddr_real tau[{n}];   /* torque (force) commands after the limit */",
        f"    int saturated[{n}];   /* 1 where the limit clipped this tick */",
    ]
    struct = "typedef struct ddr_servo_state {\n" + "\n".join(state_lines) + "\n} ddr_servo_state;"
    protos = [
        f"void ddr_servo_init(ddr_servo_state *s, const ddr_real theta0[{n}]);",
        f"int ddr_servo_step(ddr_servo_state *s, const ddr_real theta[{n}], const ddr_real theta_r[{n}],\n"
        f"                   const ddr_real dtheta_r[{n}], const ddr_real ddtheta_r[{n}],\n"
        f"                   ddr_real tau[{n}]);",
        f"void ddr_servo_model(const ddr_real th[{n}], const ddr_real dth[{n}], ddr_real M[{n}][{n}], "
        f"ddr_real h[{n}]);",
    ]
    robot = scenario["robot"]
    robot_name = robot.get("example") or Path(str(robot["urdf"] or "bundled")).name
    dob_text = "off" if dob is None else f"{c['dob']['bandwidth_hz']:g} Hz"
    libm = "sin, cos" + (", sqrt (a clipped torque's v, n > 2)" if limited and n > 2 else "")
    header = f"""/* ddr_servo.h: the servo controller of a ddrobot scenario, generated by `ddrobot export`
 * (code hash {{digest}}). Do not edit: regenerate.
 *
 * Robot: {robot_name}, {n} motors
{motors}
 *
 * Controller: feedback "{c["feedback"]}", PD {c["pd"]["bandwidth_hz"]:g} Hz (damping {c["pd"]["damping"]:g}),
 *   DOB {dob_text}, observer {c["observer"]["bandwidth_hz"]:g} Hz, filter F {c["filter"]["cutoff_hz"]:g} Hz,
 *   notch {c["notch"]["center_hz"]:g} Hz, delay alignment {delay} periods; precision {precision}.
 * The coefficients were computed for a servo rate of {rate:g} Hz (DDR_DT = {1.0 / rate!r} s): call
 * ddr_servo_step at exactly that rate; another rate needs a new export.
 *
 * Units: rad, rad/s, rad/s² and N m on a revolute motor; m, m/s, m/s² and N on a prismatic one.
 *
 * Call contract:
 *   ddr_servo_init(&s, theta0)   once, with the first encoder reading (state at rest there).
 *   ddr_servo_step(&s, theta, theta_r, dtheta_r, ddtheta_r, tau)   once per servo tick: the
 *     encoder positions of this tick and the reference position, rate and acceleration in;
 *     the torque (force) commands out, already within the limits; returns the number of
 *     clipped motors. Every estimate of the tick is then readable from s (raw, filtered,
 *     observed, synthetic velocity, v, d_hat, ...).
 *   ddr_servo_model(th, dth, M, h)   the controller's model alone: M(θ) and h(θ, θ̇) + g(θ).
 * The state is plain data ({{state_bytes}} bytes here in the SIL build): copy it, keep one per
 * axis group; no heap, no globals, re-entrant. libm: {libm}. Stack: under 8 kB.
 */
#ifndef DDR_SERVO_H
#define DDR_SERVO_H

#define DDR_N {n}
#define DDR_NX {nx}
#define DDR_DELAY {delay}
#define DDR_RATE_HZ {lit(rate)}
#define DDR_DT {lit(1.0 / rate)}
#define DDR_HAS_DOB {int(dob is not None)}
#define DDR_HAS_NOTCH {int(has_notch)}

typedef {real} ddr_real;

{struct}

{chr(10).join(protos)}

#endif
"""
    # ---- source
    sin, cos, sqrt = ("sinf", "cosf", "sqrtf") if precision == "single" else ("sin", "cos", "sqrt")
    out: list[str] = [
        "/* ddr_servo.c: generated by `ddrobot export` (see ddr_servo.h). Do not edit: regenerate.",
        " * Build with -ffp-contract=off for the bits of the reference (fused multiply-adds change",
        " * the last digits, not the behaviour). */",
        '#include "ddr_servo.h"',
        "#include <math.h>",
        "",
        f"#define DDR_SIN {sin}",
        f"#define DDR_COS {cos}",
        "",
        _c_array("DDR_KP", _per_motor(sk.gains[0], n), lit) + "  /* 1/s² */",
        _c_array("DDR_KD", _per_motor(sk.gains[1], n), lit) + "  /* 1/s */",
    ]
    if limited:
        out.append(_c_array("DDR_LIMIT", limits, lit) + "  /* N m (N on a prismatic motor) */")
    for ch in range(est_channels):
        out.append(_c_array(f"DDR_X0_{ch}", [float(x) for x in gain0[ch]], lit)
                   + "  /* estimator state at rest per unit θ0 */")  # fmt: skip
    out.append("")
    for ch in range(est_channels):
        doc = (
            f"combined velocity estimators{'' if est_channels == 1 else f', motor {ch}'}: "
            "b = [x, θ, v_seen]; y = raw, filtered, observed, synthetic" + (", notch" if has_notch else "")
        )
        out += [_lti_function(f"ddr_est_{ch}", sk.estimator[ch], nx, lit, doc), ""]
    if dob is not None:
        for ch in range(sk.dob.shape[0]):
            out += [
                _lti_function(
                    f"ddr_dob_{ch}", sk.dob[ch], 1, lit, "disturbance observer: b = [x, θ̇s, v_seen]; y = d̂"
                ),
                "",
            ]  # noqa: E501
    out += [
        "/* M(θ) (rotors included) and h(θ, θ̇) + g(θ) of the controller's model, motor coordinates:",
        " * the RNEA and CRBA of ddrobot.kernels traced on the Pinocchio model's tree. */",
        protos[2][:-1],
        "{",
        *model_lines,
        *(f"    M[{r}][{j}] = {m_expr[r][j]};" for r in range(n) for j in range(n)),
        *(f"    h[{r}] = {h_expr[r]};" for r in range(n)),
        "}",
        "",
    ]
    if limited:
        out += _solve_c(n, sqrt)

    def est_call(i: int) -> str:
        return f"ddr_est_{0 if est_channels == 1 else i}"

    def dob_call(i: int) -> str:
        return f"ddr_dob_{0 if sk.dob.shape[0] == 1 else i}"

    out += [
        protos[0][:-1],
        "{",
        "    static const ddr_servo_state zero;",
        "    int i;",
        "    *s = zero;",
        "    for (i = 0; i < DDR_N; ++i) {",
        "        int r;",
        "        for (r = 0; r < DDR_NX; ++r)",
        f"            s->est[i][r] = DDR_X0_{0 if est_channels == 1 else 'i'}[r] * theta0[i];"
        if est_channels == 1
        else "            s->est[i][r] = ddr_x0(i, r) * theta0[i];",
        "        s->est[i][DDR_NX] = theta0[i];",
        "    }",
        "}",
        "",
        protos[1][:-1],
        "{",
        f"    ddr_real v_seen[{n}], y[{ny}], v[{n}], M[{n}][{n}], h[{n}];",
        "    int i, j, clipped = 0;",
    ]
    if delay > 0:
        out += [
            "    for (i = 0; i < DDR_N; ++i) {  /* the v of the torque that acted over the last period */",
            "        v_seen[i] = s->in_flight[s->head][i];",
            "        s->in_flight[s->head][i] = s->v_prev[i];",
            "    }",
            "    s->head = (s->head + 1) % DDR_DELAY;",
        ]
    else:
        out.append("    for (i = 0; i < DDR_N; ++i) v_seen[i] = s->v_prev[i];")
    body = ["    for (i = 0; i < DDR_N; ++i) {",
            "        s->est[i][DDR_NX] = theta[i];",
            "        s->est[i][DDR_NX + 1] = v_seen[i];"]  # fmt: skip
    if est_channels == 1:
        body.append(f"        {est_call(0)}(s->est[i], y);")
    else:
        cases = [f"        case {i}: {est_call(i)}(s->est[i], y); break;" for i in range(n)]
        body += ["        switch (i) {", *cases, "        }"]
    body += [f"        s->{name}[i] = y[{j}];" for j, (name, _) in enumerate(fields[:-1])]
    body += [f"        s->feedback[i] = y[{select}];",
             "        v[i] = ddtheta_r[i] + DDR_KP[i] * (theta_r[i] - theta[i])"
             " + DDR_KD[i] * (dtheta_r[i] - s->feedback[i]);",
             "    }"]  # fmt: skip  # noqa: E501
    out += body
    if dob is not None:
        out += ["    for (i = 0; i < DDR_N; ++i) {",
                "        ddr_real d;",
                "        s->dob[i][1] = s->feedback[i];",
                "        s->dob[i][2] = v_seen[i];"]  # fmt: skip
        if sk.dob.shape[0] == 1:
            out.append(f"        {dob_call(0)}(s->dob[i], &d);")
        else:
            cases = [f"        case {i}: {dob_call(i)}(s->dob[i], &d); break;" for i in range(n)]
            out += ["        switch (i) {", *cases, "        }"]
        out += ["        s->d_hat[i] = d;", "        v[i] = v[i] - d;", "    }"]
    else:
        out.append("    for (i = 0; i < DDR_N; ++i) s->d_hat[i] = 0;")
    out += [
        "    ddr_servo_model(theta, s->feedback, M, h);  /* M̂ and ĥ + ĝ: the model compensates gravity */",
        "    for (i = 0; i < DDR_N; ++i) {",
        "        ddr_real acc = 0;",
        "        for (j = 0; j < DDR_N; ++j) acc += M[i][j] * v[j];",
        "        s->tau[i] = acc + h[i];",
    ]
    if limited:
        out += [
            "        s->saturated[i] = s->tau[i] > DDR_LIMIT[i] || s->tau[i] < -DDR_LIMIT[i];",
            "        clipped += s->saturated[i];",
            "    }",
            "    if (clipped) {  /* clip, and the v of the clipped torque: M v = τ − h */",
            "        ddr_real force[DDR_N];",
            "        for (i = 0; i < DDR_N; ++i) {",
            "            const ddr_real t = s->tau[i] < -DDR_LIMIT[i] ? -DDR_LIMIT[i] : s->tau[i];",
            "            s->tau[i] = t > DDR_LIMIT[i] ? DDR_LIMIT[i] : t;",
            "            force[i] = s->tau[i] - h[i];",
            "        }",
            "        ddr_solve(M, force, v);",
            "    }",
        ]
    else:
        out += ["        s->saturated[i] = 0;", "    }"]
    out += [
        "    for (i = 0; i < DDR_N; ++i) {",
        "        s->v_prev[i] = v[i];",
        "        s->v[i] = v[i];",
        "        tau[i] = s->tau[i];",
        "    }",
        "    return clipped;",
        "}",
        "",
    ]
    if est_channels > 1:  # per-motor estimator channels: the rest state's table by motor
        table = ", ".join(f"DDR_X0_{ch}" for ch in range(est_channels))
        getter = ["static ddr_real ddr_x0(int i, int r)", "{",
                  f"    static const ddr_real *const t[{est_channels}] = {{{table}}};",
                  "    return t[i][r];", "}", ""]  # fmt: skip
        at = out.index(protos[0][:-1])
        out[at:at] = getter
    source = "\n".join(out)
    digest = hashlib.sha256((header + source).encode()).hexdigest()[:16]
    cdef = "\n".join([f"typedef {real} ddr_real;", struct, *protos])
    readme = _readme(scenario, precision, n, rate, delay, libm)
    header = header.replace(
        "{state_bytes}", str(_state_bytes(state_lines, 4 if precision == "single" else 8))
    )
    files = {"ddr_servo.h": header.replace("{digest}", digest), "ddr_servo.c": source, "README.md": readme}
    return ExportedServo(files, cdef, n, precision, digest)


def _state_bytes(state_lines: list[str], real: int) -> int:
    """sizeof(ddr_servo_state) on the usual ABIs (int 4 bytes, each member at its alignment)."""
    size = 0
    for line in state_lines:
        decl = line.split("/*")[0].strip().rstrip(";")
        kind, _, rest = decl.partition(" ")
        width = real if kind == "ddr_real" else 4
        count = 1
        for dim in re.findall(r"\[(\d+)\]", rest):
            count *= int(dim)
        size = -(-size // width) * width + width * count
    return -(-size // real) * real


def _solve_c(n: int, sqrt: str) -> list[str]:
    """``kernels._solve``: M x = b for the symmetric positive-definite M (closed form for 2×2)."""
    head = [f"static void ddr_solve(const ddr_real m[{n}][{n}], const ddr_real b[{n}], ddr_real x[{n}])", "{"]
    if n == 2:
        return head + [
            "    const ddr_real det = m[0][0] * m[1][1] - m[0][1] * m[1][0];",
            "    x[0] = (m[1][1] * b[0] - m[0][1] * b[1]) / det;",
            "    x[1] = (m[0][0] * b[1] - m[1][0] * b[0]) / det;",
            "}",
            "",
        ]
    return head + [
        f"    ddr_real lu[{n}][{n}];",
        "    int i, j, k;",
        f"    for (i = 0; i < {n}; ++i)",
        "        for (j = 0; j <= i; ++j) {",
        "            ddr_real acc = m[i][j];",
        "            for (k = 0; k < j; ++k) acc -= lu[i][k] * lu[j][k];",
        f"            lu[i][j] = i == j ? {sqrt}(acc) : acc / lu[j][j];",
        "        }",
        f"    for (i = 0; i < {n}; ++i) {{",
        "        ddr_real acc = b[i];",
        "        for (k = 0; k < i; ++k) acc -= lu[i][k] * x[k];",
        "        x[i] = acc / lu[i][i];",
        "    }",
        f"    for (i = {n} - 1; i >= 0; --i) {{",
        "        ddr_real acc = x[i];",
        f"        for (k = i + 1; k < {n}; ++k) acc -= lu[k][i] * x[k];",
        "        x[i] = acc / lu[i][i];",
        "    }",
        "}",
        "",
    ]


def _readme(scenario: dict[str, Any], precision: str, n: int, rate: float, delay: int, libm: str) -> str:
    return f"""# The servo controller as C (`ddrobot export`)

`ddr_servo.h` and `ddr_servo.c` are the servo of this scenario ({n} motors,
feedback `{scenario["controller"]["feedback"]}`, {precision} precision), generated from the
scenario and the controller's Pinocchio model. Every coefficient was computed for a servo rate of
**{rate:g} Hz**: the code is only right at that rate. Regenerate after any change of the scenario.

## Into the firmware

1. Add both files to the drive's build (C99; no heap, no globals, libm: {libm}).
   Compile with `-O2 -ffp-contract=off` to get the bits of the simulation (fused multiply-adds
   change the last digits only).
2. At start-up, after the first encoder reading: `ddr_servo_init(&state, theta0);`
3. In the servo interrupt, once per period: read the encoders (rad; m on a linear axis), take the
   reference θr, θ̇r, θ̈r of this tick, call
   `ddr_servo_step(&state, theta, theta_r, dtheta_r, ddtheta_r, tau);` and write `tau`
   (N m; N on a linear axis) to the current loops. The torques are already within the limits.
4. The estimates of the tick (raw, filtered, observed, synthetic velocity, v, d̂, …) are fields
   of the state, for logging.

The servo accounts for a computation delay of {delay} periods (the scenario's
`controller.delay_samples` with `controller.observer.delay_aligned`): the torque computed at a
tick is assumed to act {delay} periods later. If the drive's delay differs, export again with it.

Checked in the loop: `ddrobot simulate --set controller.implementation='"c"'` closes the
simulated plant's loop with this code (docs/export.md).
"""


def write_export(
    scenario: dict[str, Any], servo: Any, out: str | os.PathLike[str], precision: str = "double"
) -> Path:
    """Generate and write the files of ``servo`` (the scenario's) into ``out``, all or nothing:
    into a temporary folder beside it, then renamed (or, into an existing folder, each file
    replaced atomically)."""
    from ddrobot.atomic import check_folder, writing

    exported = generate(scenario, precision, servo)  # any InputError before anything is written
    check_folder(out)
    target = Path(out)
    with writing(target):
        parent = target.absolute().parent
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{target.name}.export-"))
        try:
            for name, text in exported.files.items():
                (tmp / name).write_text(text, encoding="utf-8")
            if target.exists() and not any(target.iterdir()):
                target.rmdir()
            if target.exists():
                for name in exported.files:
                    os.replace(tmp / name, target / name)
                tmp.rmdir()
            else:
                os.rename(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return target


# ----------------------------------------------------------------------------------------------
# compiled with cffi, in the loop

_BENCH_C = r"""
#include <time.h>
static double ddr_now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}
/* per-call time (ns) of ddr_servo_step in `batches` batches of `calls` calls, on a slow sine */
void ddr_bench_steps(int batches, int calls, const ddr_real *theta0, double *ns)
{
    ddr_servo_state s;
    ddr_real th[DDR_N], r[DDR_N], dr[DDR_N], ddr[DDR_N], tau[DDR_N];
    int b, c, i;
    long k = 0;
    ddr_servo_init(&s, theta0);
    for (b = 0; b < batches; ++b) {
        double t0 = ddr_now_ns();
        for (c = 0; c < calls; ++c, ++k) {
            for (i = 0; i < DDR_N; ++i) {
                double ph = 1e-3 * (double)k;
                r[i] = theta0[i] + (ddr_real)(0.01 * sin(ph));
                dr[i] = (ddr_real)(0.01 * cos(ph));
                ddr[i] = (ddr_real)(-0.01 * sin(ph));
                th[i] = r[i] + (ddr_real)1e-5;
            }
            ddr_servo_step(&s, th, r, dr, ddr, tau);
        }
        ns[b] = (ddr_now_ns() - t0) / calls;
    }
}
"""
_BENCH_CDEF = "void ddr_bench_steps(int batches, int calls, const ddr_real *theta0, double *ns);"


def _compiler() -> str:
    """The C compiler setuptools will call (``$CC`` or Python's own); InputError if absent."""
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    exe = cc.split()[0]
    if shutil.which(exe) is None:
        raise InputError(
            f"controller.implementation: the C code needs a C compiler; {exe!r} was not found "
            "(install one, or set CC)"
        )
    return exe


def _cache_root() -> Path:
    env = os.environ.get("DDROBOT_C_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ddrobot" / "c"


def compile_servo(exported: ExportedServo) -> tuple[Any, Any]:
    """(ffi, lib) of the generated code, built by cffi in API mode (``-O2``) in a cache folder
    keyed by the code's hash (a rebuild only when the code changes)."""
    import cffi

    key = hashlib.sha256(
        (exported.digest + exported.cdef + cffi.__version__ + sys.version + " ".join(CFLAGS)).encode()
    ).hexdigest()[:20]
    module = f"_ddr_servo_{key}"
    root = _cache_root()
    final = root / key
    found = list(final.glob(f"{module}*.so")) + list(final.glob(f"{module}*.pyd"))
    if not found:
        _compiler()
        root.mkdir(parents=True, exist_ok=True)
        build = Path(tempfile.mkdtemp(dir=root, prefix=f".{key}-"))
        try:
            for name, text in exported.files.items():
                (build / name).write_text(text, encoding="utf-8")
            ffi = cffi.FFI()
            ffi.cdef(exported.cdef + "\n" + _BENCH_CDEF)
            ffi.set_source(module, '#include "ddr_servo.h"\n#include <math.h>\n'
                           + _BENCH_C, sources=[str(build / "ddr_servo.c")], include_dirs=[str(build)],
                           extra_compile_args=list(CFLAGS))  # fmt: skip
            try:
                ffi.compile(tmpdir=str(build), verbose=False)
            except Exception as exc:  # cffi.VerificationError, setuptools' CompileError
                raise InputError(f"controller.implementation: compiling the C code failed ({exc})") from None
            try:
                os.rename(build, final)
            except OSError:  # another process built it first
                shutil.rmtree(build, ignore_errors=True)
        finally:
            if build.exists():
                shutil.rmtree(build, ignore_errors=True)
        found = list(final.glob(f"{module}*.so")) + list(final.glob(f"{module}*.pyd"))
    if module in sys.modules:
        mod = sys.modules[module]
    else:
        spec = importlib.util.spec_from_file_location(module, found[0])
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        sys.modules[module] = mod
    return mod.ffi, mod.lib


class CServo:
    """The generated C servo behind ``ServoController``'s ``reset``/``step`` (the readable loop's
    interface); ``motion``, ``estimator`` and ``delay_samples`` are the Python servo's."""

    def __init__(self, servo: Any, exported: ExportedServo) -> None:
        self.python = servo
        self.motion, self.estimator, self.delay_samples = servo.motion, servo.estimator, servo.delay_samples
        self.exported = exported
        self.ffi, self.lib = compile_servo(exported)
        self.n = exported.n
        self.real = np.float32 if exported.precision == "single" else np.float64
        self.notch = servo.estimator.notch is not None

    @property
    def dt(self) -> float:
        return self.python.dt

    def state_bytes(self) -> int:
        return int(self.ffi.sizeof("ddr_servo_state"))

    def _in(self, x: Any) -> Any:
        return self.ffi.from_buffer("ddr_real[]", np.ascontiguousarray(x, dtype=self.real))

    def reset(self, theta0: Any) -> Any:
        state = self.ffi.new("ddr_servo_state *")
        self.lib.ddr_servo_init(state, self._in(np.atleast_1d(theta0)))
        return state

    def _field(self, state: Any, name: str) -> np.ndarray:
        return np.array(self.ffi.unpack(getattr(state, name), self.n), dtype=float)

    def step(self, state: Any, theta: Any, theta_r: Any, dtheta_r: Any, ddtheta_r: Any) -> Any:
        from controllers.servo import ControlOutput
        from controllers.velocity import VelocityEstimates

        tau = np.empty(self.n, dtype=self.real)
        self.lib.ddr_servo_step(state, self._in(theta), self._in(theta_r), self._in(dtheta_r),
                                self._in(ddtheta_r), self.ffi.from_buffer("ddr_real[]", tau))  # fmt: skip
        f = self._field
        notch = f(state, "notch") if self.notch else np.full(self.n, np.nan)
        velocity = VelocityEstimates(f(state, "raw"), f(state, "filtered"), f(state, "observed"),
                                     f(state, "synthetic"), notch, f(state, "feedback"))  # fmt: skip
        saturated = np.array(self.ffi.unpack(state.saturated, self.n), dtype=bool)
        return ControlOutput(tau.astype(float), f(state, "v"), f(state, "d_hat"), saturated, velocity)

    def run(self, theta: Any, theta_r: Any, dtheta_r: Any, ddtheta_r: Any) -> dict[str, np.ndarray]:
        """Replay logged series (N, n) from ``reset(theta[0])``: tau, v, d_hat, feedback (N, n)."""
        state = self.reset(np.asarray(theta[0]))
        logs: dict[str, list[np.ndarray]] = {"tau": [], "v": [], "d_hat": [], "feedback": []}
        for k in range(len(theta)):
            out = self.step(state, theta[k], theta_r[k], dtheta_r[k], ddtheta_r[k])
            for key, value in (("tau", out.tau), ("v", out.v), ("d_hat", out.d_hat),
                               ("feedback", out.velocity.feedback)):  # fmt: skip
                logs[key].append(value)
        return {key: np.array(value) for key, value in logs.items()}


def c_servo(servo: Any, scenario: dict[str, Any]) -> CServo:
    """The scenario's servo as compiled C (``controller.implementation`` "c" or "c-single")."""
    implementation = scenario["controller"].get("implementation", "python")
    if implementation not in IMPLEMENTATIONS[1:]:
        raise InputError(
            f"controller.implementation: {implementation!r} is not allowed; "
            f"use one of {', '.join(IMPLEMENTATIONS)}"
        )
    precision = "single" if implementation == "c-single" else "double"
    return CServo(servo, generate(scenario, precision, servo=servo))


def step_cost(
    scenario: dict[str, Any], servo: Any, precision: str = "double", calls: int = 100_000
) -> dict[str, Any]:
    """The C step of ``servo`` (the scenario's): its time per tick (median over ``calls`` calls,
    in batches of 100, -O2) and the state's size, against the scenario's servo period."""
    c = CServo(servo, generate(scenario, precision, servo=servo))
    per = 100
    batches = max(1, calls // per)
    ns = np.zeros(batches)
    theta0 = np.ascontiguousarray(servo.motion.dynamics.neutral() + 0.1, dtype=c.real)
    c.lib.ddr_bench_steps(
        batches, per, c.ffi.from_buffer("ddr_real[]", theta0), c.ffi.from_buffer("double[]", ns)
    )
    period_us = 1e6 / scenario["controller"]["rate_hz"]
    step_us = float(np.median(ns)) * 1e-3
    return {"step_us": step_us, "state_bytes": c.state_bytes(), "period_us": period_us,
            "share_of_period": step_us / period_us, "motors": c.n}  # fmt: skip
