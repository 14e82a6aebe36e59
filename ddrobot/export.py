"""The servo controller as C99 for a drive (``ddrobot export``), and the same code in the loop.

:func:`generate` writes ``ddr_servo.h`` and ``ddr_servo.c`` for one resolved scenario: a state
struct, :c:func:`ddr_servo_init` (from the first encoder reading, as ``ServoController.reset``),
:c:func:`ddr_servo_step` (one servo tick, as ``ServoController.step``) and
:c:func:`ddr_servo_model` (M̂(θ) and ĥ(θ, θ̇) + ĝ(θ) of the controller's model).

The tick is ``ddr_servo_tick``, the servo of the symbolic model (:mod:`ddrobot.engine.symbolic`,
``servo_model``: the estimators and the disturbance observer on their discrete coefficients, the
PD law, M̂ and ĥ + ĝ by the kernels' RNEA and CRBA, the torque limit and the re-solved v of a
clipped torque) printed by :mod:`ddrobot.engine.ccode`: the very function the generated engine
runs in every simulation (``sim.engine = "c"``), so every simulation exercises the export. Its
coefficients (gains, filters, the model's inertias) are a constant table ``DDR_P`` here and a
runtime vector in the loop. The computation-delay alignment is ``ServoController.step``'s.

Numbers are written with ``repr(float)`` (17 significant digits), so in double precision the C
code gives the engine's bits (``-ffp-contract=off``; to 1e-12 N m of ``ServoController.step``,
which sums in another order). ``precision="single"`` writes the same code on ``float``. The files
compile cleanly with ``gcc -std=c99 -pedantic -Wall -Wextra -Werror``.

:func:`compile_servo` builds the generated code with the system C compiler through cffi (API mode,
``-O2``, cached by the code's hash) and :class:`CServo` closes the plant loop with it
(``controller.implementation = "c"`` or ``"c-single"``, docs/export.md).
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import re
import shutil
import sys
import sysconfig
import tempfile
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


def _per_motor(value: Any, n: int) -> list[float]:
    return [float(x) for x in np.broadcast_to(np.asarray(value, dtype=float), (n,))]


def _c_array(name: str, values: list[float], lit: Any) -> str:
    body = ",\n    ".join(", ".join(lit(v) for v in values[i : i + 4]) for i in range(0, len(values), 4))
    return f"static const ddr_real {name}[{max(len(values), 1)}] = {{\n    {body or lit(0.0)}\n}};"


def generate(scenario: dict[str, Any], precision: str, servo: Any) -> ExportedServo:
    """``ddr_servo.h``, ``ddr_servo.c`` and ``README.md`` of a resolved scenario's servo
    (``ddrobot.simulation.build_servo`` of it: the caller builds it, so export needs no simulation).

    Raises InputError for an unknown precision or a controller model the engine cannot evaluate
    (:class:`~ddrobot.fast_dynamics.UnsupportedModel`).
    """
    import casadi as ca

    from ddrobot.engine.ccode import c_function
    from ddrobot.engine.parameters import BODY_PARAMETERS, servo_parameters
    from ddrobot.engine.symbolic import model_function, servo_model
    from ddrobot.fast_dynamics import tree_of
    from ddrobot.fast_loop import servo_kernel

    if precision not in PRECISIONS:
        raise InputError(f"--precision: {precision!r} is not allowed; use one of {', '.join(PRECISIONS)}")
    model = servo.motion.dynamics
    n = model.nq
    tree_of(model)  # checked against Pinocchio; UnsupportedModel (an InputError) names the joint
    sk = servo_kernel(servo, n)
    tick = servo_model(sk)
    est, dob = servo.estimator, servo.motion.dob
    nx, ny = tick.nx, tick.ny
    has_notch = est.notch is not None
    delay = int(servo.delay_samples)
    c = scenario["controller"]
    rate = float(c["rate_hz"])
    single = precision == "single"
    lit = _literal(precision)
    real = "float" if single else "double"
    params = servo_parameters(sk)
    n_tree = BODY_PARAMETERS * sk.tree.links.shape[0] + n
    theta, dtheta, pi = ca.SX.sym("th", n), ca.SX.sym("dth", n), ca.SX.sym("pi", n_tree)
    mass, nle = model_function(sk.tree, theta, dtheta, pi)
    model_fn = ca.Function("ddr_servo_model_p", [theta, dtheta, pi], [ca.vec(mass.T), nle],
                           ["th", "dth", "pi"], ["m", "h"])  # fmt: skip

    limits = _per_motor(np.inf if servo.motion.torque_limit is None else servo.motion.torque_limit, n)
    kinds = list(model.joint_kinds)
    units = ["m" if k == "prismatic" else "rad" for k in kinds]
    efforts = ["N" if k == "prismatic" else "N m" for k in kinds]
    channels = sk.estimator.shape[0]
    gain0 = est.discrete.equilibrium(np.ones(max(channels, 1)), 0.0).buffer[:, :nx]  # x per unit θ0

    # ---- header
    fields = [("raw", "backward difference of the encoder position"),
              ("filtered", "low-pass F of raw (the conventional feedback)"),
              ("observed", "state observer velocity x2"),
              ("synthetic", "x2 + F (raw - x2), the model-correction feedback")]  # fmt: skip
    if has_notch:
        fields.append(("notch", "F of the notch-filtered raw"))
    motors = "\n".join(
        f" *   motor {i}: {model.motor_names[i]} ({kinds[i]}): position in {units[i]}, rate in "
        f"{units[i]}/s, command in {efforts[i]}, limit {limits[i]:g} {efforts[i]}"
        for i in range(n)
    )
    state_lines = [
        f"    ddr_real est[{n * nx}];   /* the velocity estimators' states, {nx} per motor */",
        f"    ddr_real dob[{n}];   /* disturbance observer states (unused without a DOB) */",
        f"    ddr_real v_prev[{n}];   /* v of the last tick (unit-inertia acceleration) */",
    ]
    if delay > 0:
        state_lines += [
            f"    ddr_real in_flight[{delay}][{n}];   /* v of the last {delay} ticks, oldest at head */",
            "    int head;",
        ]
    rate_units = "/".join(sorted(set(units)))
    state_lines += [f"    ddr_real {name}[{n}];   /* {doc}, {rate_units}/s */" for name, doc in fields]
    state_lines += [
        f"    ddr_real feedback[{n}];   /* the fed-back one ({c['feedback']}), {rate_units}/s */",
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
    if est.notch is None:
        notch_text = "none,"
    else:
        centres = np.broadcast_to(np.asarray(est.notch.center, dtype=float) / (2 * np.pi), (n,))
        notch_text = "/".join(f"{f:.4g}" for f in centres) if len(set(centres)) > 1 else f"{centres[0]:.4g}"
        notch_text += " Hz,"
    width = 4 if single else 8
    stack = width * (tick.function.sz_w() + n * (6 + ny + 2 * nx))
    robot = scenario["robot"]
    robot_name = robot.get("example") or Path(str(robot["urdf"] or "bundled")).name
    dob_text = "off" if dob is None else f"{c['dob']['bandwidth_hz']:g} Hz"
    libm = "sin, cos, sqrt, fabs, fmin, fmax"
    header = f"""/* ddr_servo.h: the servo controller of a ddrobot scenario, generated by `ddrobot export`
 * (code hash {{digest}}). Do not edit: regenerate.
 *
 * Robot: {robot_name}, {n} motors
{motors}
 *
 * Controller: feedback "{c["feedback"]}", PD {c["pd"]["bandwidth_hz"]:g} Hz (damping {c["pd"]["damping"]:g}),
 *   DOB {dob_text}, observer {c["observer"]["bandwidth_hz"]:g} Hz, filter F {c["filter"]["cutoff_hz"]:g} Hz,
 *   notch {notch_text} delay alignment {delay} periods; precision {precision}.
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
 * axis group; no heap, no globals, re-entrant. libm: {libm}. Stack: about {stack} bytes in
 * ddr_servo_step (its registers and arrays; the compiler may keep some in CPU registers).
 */
#ifndef DDR_SERVO_H
#define DDR_SERVO_H

#define DDR_N {n}
#define DDR_NX {nx}
#define DDR_NY {ny}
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
    x0 = [float(gain0[0 if channels == 1 else i][r]) for i in range(n) for r in range(nx)]
    out: list[str] = [
        "/* ddr_servo.c: generated by `ddrobot export` (see ddr_servo.h). Do not edit: regenerate.",
        " * Build with -ffp-contract=off for the bits of the simulation (fused multiply-adds change",
        " * the last digits, not the behaviour). */",
        '#include "ddr_servo.h"',
        "#include <math.h>",
        "",
        "/* The tick's coefficients: the estimators' and the DOB's nonzero discrete coefficients, kp",
        " * (1/s²), kd (1/s) and the limit per motor, the fed-back estimate (0 raw, 1 filtered,",
        " * 2 observed, 3 synthetic, 4 notch), then the controller model's inertial parameters",
        " * (per body: mass, centre of mass, inertia about it; then the rotor inertias). */",
        _c_array("DDR_P", [float(v) for v in params], lit),
        "/* the estimators' states at rest per unit θ0, per motor */",
        _c_array("DDR_X0", x0, lit),
        "",
        c_function(tick.function, "one servo tick (ddrobot.engine.symbolic.servo_model), as the engine runs",
                   single),  # fmt: skip
        c_function(model_fn, "M (row-major) and h + g of the controller's model on its inertial parameters",
                   single),  # fmt: skip
        protos[2][:-1],
        "{",
        "    ddr_model_flat:;",
        "}",
        "",
    ]
    # ddr_servo_model: the flat model function on DDR_P's inertial parameters
    out[out.index("    ddr_model_flat:;")] = "\n".join([
        f"    ddr_real m[{n * n}];",
        "    int i, j;",
        f"    ddr_servo_model_p(th, dth, DDR_P + {len(params) - n_tree}, m, h);",
        "    for (i = 0; i < DDR_N; ++i)",
        "        for (j = 0; j < DDR_N; ++j)",
        "            M[i][j] = m[i * DDR_N + j];",
    ])  # fmt: skip
    out += [
        protos[0][:-1],
        "{",
        "    static const ddr_servo_state zero;",
        "    int i, r;",
        "    *s = zero;",
        "    for (i = 0; i < DDR_N; ++i)",
        "        for (r = 0; r < DDR_NX; ++r)",
        "            s->est[i * DDR_NX + r] = DDR_X0[i * DDR_NX + r] * theta0[i];",
        "}",
        "",
        protos[1][:-1],
        "{",
        f"    ddr_real v_seen[{n}], ref[{3 * n}], y[{n * ny}], est[{n * nx}], dob[{n}], sat[{n}];",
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
    out += [
        "    for (i = 0; i < DDR_N; ++i) {",
        "        ref[i] = theta_r[i];",
        "        ref[DDR_N + i] = dtheta_r[i];",
        "        ref[2 * DDR_N + i] = ddtheta_r[i];",
        "    }",
        "    ddr_servo_tick(theta, ref, v_seen, s->est, s->dob, DDR_P, s->tau, s->v, s->d_hat, y,",
        "                   s->feedback, est, dob, sat);",
        "    for (j = 0; j < DDR_N * DDR_NX; ++j)",
        "        s->est[j] = est[j];",
        "    for (i = 0; i < DDR_N; ++i) {",
        "        s->dob[i] = dob[i];",
        "        s->saturated[i] = sat[i] != 0;",
        "        clipped += s->saturated[i];",
        "        s->v_prev[i] = s->v[i];",
        "        tau[i] = s->tau[i];",
        *(f"        s->{name}[i] = y[i * DDR_NY + {j}];" for j, (name, _) in enumerate(fields)),
        "    }",
        "    return clipped;",
        "}",
        "",
    ]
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


def compile_servo(exported: ExportedServo) -> tuple[Any, Any]:
    """(ffi, lib) of the generated code, built by cffi in API mode (``-O2``) in a cache folder
    keyed by the code's hash (a rebuild only when the code changes)."""
    import cffi

    key = hashlib.sha256(
        (exported.digest + exported.cdef + cffi.__version__ + sys.version + " ".join(CFLAGS)).encode()
    ).hexdigest()[:20]
    module = f"_ddr_servo_{key}"
    from ddrobot.engine.build import cache_root

    root = cache_root()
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
