/* The closed loop of Fig. 2 in C: one call runs a chunk of servo ticks (ddrobot.engine).
 *
 * This file is appended to the generated model (ddr_plant_rhs, ddr_servo_tick and the DDR_*
 * sizes, ddrobot/engine/generate.py). It is the numba loop of ddrobot/kernels.py (run_ticks,
 * rk4_step) in the same order of operations: read the encoder, run the servo tick, queue the
 * torque through the computation delay, clip it, log, then integrate the plant over the servo
 * period with the torque held by DDR-substep classical RK4 steps. Units: s, rad, rad/s, N m. */

#define DDR_CONTINUE 0
#define DDR_FINISHED 1
#define DDR_SATURATED 2
#define DDR_DIVERGED 3

static void ddr_rk4(double t, double *y, const double *command, double dt, int substeps,
                    const double *p, double stages[5][DDR_NS])
{
    const double h = dt / substeps;
    double *k1 = stages[0], *k2 = stages[1], *k3 = stages[2], *k4 = stages[3], *tmp = stages[4];
    int s, j;
    for (s = 0; s < substeps; ++s) {
        const double ts = t + s * h, half = ts + 0.5 * h, end = ts + h;
        if (s > 0)
            ddr_plant_rhs(&ts, y, command, p, k1);
        for (j = 0; j < DDR_NS; ++j)
            tmp[j] = y[j] + 0.5 * h * k1[j];
        ddr_plant_rhs(&half, tmp, command, p, k2);
        for (j = 0; j < DDR_NS; ++j)
            tmp[j] = y[j] + 0.5 * h * k2[j];
        ddr_plant_rhs(&half, tmp, command, p, k3);
        for (j = 0; j < DDR_NS; ++j)
            tmp[j] = y[j] + h * k3[j];
        ddr_plant_rhs(&end, tmp, command, p, k4);
        for (j = 0; j < DDR_NS; ++j)
            y[j] = y[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
}

/* Ticks k0 ... k1 - 1 (or until a stop rule). Arrays as ddrobot.kernels.run_ticks takes them:
 * encoder[1 + n] noise (counts) and the resolution per motor (0 = ideal); noise (n_ticks or 1, n);
 * ref (3, n_ticks, n); y (DDR_NS); est (n, DDR_NX) and dob (n) the servo's state;
 * pending (2, delay + 1, n); rules: max rotor velocity, max twist, stop on saturation;
 * log (16, n_ticks, n); sat_log (n_ticks, n). Returns the status; *done ticks, *event time (s). */
int ddr_run_ticks(int k0, int k1, int n_ticks, double dt, int substeps, int delay, int aligned,
                  const double *plant_p, const double *servo_p, const double *encoder,
                  const double *noise, const double *ref, double *y, double *est, double *dob,
                  double *pending, const double *rules, double *log,
                  unsigned char *sat_log, int *done, double *event)
{
    const int n = DDR_N;
    const double noise_counts = encoder[0];
    double stages[5][DDR_NS];
    double *dy = stages[0];
    double theta[DDR_N], tau[DDR_N], r3[3 * DDR_N], v_seen[DDR_N];
    double tau_c[DDR_N], v[DDR_N], d_hat[DDR_N], estimates[DDR_N * DDR_NY], feedback[DDR_N];
    double est_next[DDR_N * DDR_NX + 1], dob_next[DDR_N], sat[DDR_N];
    const int vel0 = DDR_FLEXIBLE ? 2 * DDR_N : DDR_N, link0 = DDR_FLEXIBLE ? DDR_N : 0;
    const long plane = (long)n_ticks * n;
    int k, i, j;
    for (k = k0; k < k1; ++k) {
        const double t = k * dt;
        const int slot = k % (delay + 1), seen = (k + delay - aligned) % (delay + 1);
        const int out_slot = (k + 1) % (delay + 1);
        int bad = 0;
        for (i = 0; i < n; ++i) { /* the encoder (Encoder.quantize) */
            const double resolution = encoder[1 + i];
            if (resolution > 0) {
                double counts = y[i] / resolution;
                if (noise_counts > 0)
                    counts = counts + noise_counts * noise[(long)k * n + i];
                theta[i] = rint(counts) * resolution;
            } else {
                theta[i] = y[i];
            }
        }
        for (i = 0; i < n; ++i) { /* v of tick k - 1 - aligned: of the torque applied last period */
            v_seen[i] = k > aligned ? pending[(long)(delay + 1) * n + (long)seen * n + i] : 0.0;
            for (j = 0; j < 3; ++j)
                r3[j * n + i] = ref[(long)j * plane + (long)k * n + i];
        }
        ddr_servo_tick(theta, r3, v_seen, est, dob, servo_p, tau_c, v, d_hat, estimates, feedback,
                       est_next, dob_next, sat);
        for (j = 0; j < DDR_N * DDR_NX; ++j)
            est[j] = est_next[j];
        for (i = 0; i < n; ++i) {
            dob[i] = dob_next[i];
            pending[(long)slot * n + i] = tau_c[i];
            pending[(long)(delay + 1) * n + (long)slot * n + i] = v[i];
        }
        for (i = 0; i < n; ++i) {
            const double limit = plant_p[DDR_P_LIMIT + i];
            const double command = pending[(long)out_slot * n + i];
            tau[i] = k >= delay ? fmin(fmax(command, -limit), limit) : 0.0;
        }
        ddr_plant_rhs(&t, y, tau, plant_p, dy);
        for (i = 0; i < n; ++i) {
            const long at = (long)k * n + i;
            log[0 * plane + at] = y[i];
            log[1 * plane + at] = y[vel0 + i];
            log[2 * plane + at] = y[link0 + i];
            log[3 * plane + at] = DDR_FLEXIBLE ? y[vel0 + n + i] : y[n + i];
            log[4 * plane + at] = theta[i];
            for (j = 0; j < 4; ++j)
                log[(5 + j) * plane + at] = estimates[i * DDR_NY + j];
            log[9 * plane + at] = DDR_NOTCH ? estimates[i * DDR_NY + (DDR_NY - 1)] : NAN;
            log[10 * plane + at] = feedback[i];
            log[11 * plane + at] = v[i];
            log[12 * plane + at] = d_hat[i];
            log[13 * plane + at] = tau_c[i];
            log[14 * plane + at] = DDR_LAG ? y[DDR_NMECH + i] : tau[i];
            log[15 * plane + at] = DDR_FLEXIBLE ? dy[3 * n + i] : dy[n + i];
            sat_log[at] = sat[i] != 0.0;
        }
        if (k == n_ticks - 1) {
            *done = k + 1 - k0;
            *event = t;
            return DDR_FINISHED;
        }
        if (rules[2] > 0)
            for (i = 0; i < n; ++i)
                if (sat[i] != 0.0) {
                    *done = k + 1 - k0;
                    *event = t;
                    return DDR_SATURATED;
                }
        ddr_rk4(t, y, tau, dt, substeps, plant_p, stages);
        for (j = 0; j < DDR_NS; ++j)
            bad = bad || !isfinite(y[j]);
        for (i = 0; i < n; ++i)
            bad = bad || fabs(y[vel0 + i]) > rules[0] || fabs(y[i] - y[link0 + i]) > rules[1];
        if (bad) {
            *done = k + 1 - k0;
            *event = t + dt;
            return DDR_DIVERGED;
        }
    }
    *done = k1 - k0;
    *event = (k1 - 1) * dt;
    return DDR_CONTINUE;
}

/* The plant's right-hand side alone, for the eigenvalues that choose the substeps. */
void ddr_plant_rhs_at(double t, const double *y, const double *u, const double *p, double *dy)
{
    ddr_plant_rhs(&t, y, u, p, dy);
}
