/* bridge.c (host checks only, not part of the exported library): the library behind a double interface with
   one static state, for ctypes (pmsm.export.host): the closed loop around the project's plant and the replay
   of a recorded run. It includes the library's source, to split pmsm_command where the engine splits it
   (bridge_command), and is compiled alone. */
#include <math.h>

#include "pmsm_drive.c"

static pmsm_state bridge_state;
static long steps_indefinite, runs_indefinite, run_indefinite; /* beliefs that lost definiteness */
static int start_index; /* the belief's estimated states start here (2: the reduced EKF's measured currents) */

/* whether the estimated block of the belief's covariance is positive definite (Cholesky in double) */
static int definite(const pmsm_real *P)
{
    double L[4][4];
    int i, j, k;
    for (j = start_index; j < 4; j++) {
        double d = (double)P[j * 4 + j];
        for (k = start_index; k < j; k++) d -= L[j][k] * L[j][k];
        if (!(d > 0.0)) return 0;
        L[j][j] = sqrt(d);
        for (i = j + 1; i < 4; i++) {
            double v = (double)P[i * 4 + j];
            for (k = start_index; k < j; k++) v -= L[i][k] * L[j][k];
            L[i][j] = v / L[j][j];
        }
    }
    return 1;
}

static void flush_run(void)
{
    if (run_indefinite) runs_indefinite++;
    run_indefinite = 0;
}

/* the counts of updates and of runs whose belief covariance was not positive definite (since the last call) */
void bridge_indefinite(long *steps, long *runs)
{
    flush_run();
    *steps = steps_indefinite;
    *runs = runs_indefinite;
    steps_indefinite = runs_indefinite = 0;
}

void bridge_set_start(int start) { start_index = start; }

static void belief_out(double *xh, double *Ph)
{
    pmsm_real x[4], P[16];
    int i;
    pmsm_belief(&bridge_state, x, P);
    for (i = 0; i < 4; i++) xh[i] = (double)x[i];
    for (i = 0; i < 16; i++) Ph[i] = (double)P[i];
}

/* pmsm_init from the prior, then the sample y0 (k = 0: no update); the belief written to xh, Ph */
void bridge_init(const double *x0, const double *P0, const double *y0, double *xh, double *Ph)
{
    pmsm_real x[4], P[16], y[2];
    int i;
    for (i = 0; i < 4; i++) x[i] = (pmsm_real)x0[i];
    for (i = 0; i < 16; i++) P[i] = (pmsm_real)P0[i];
    y[0] = (pmsm_real)y0[0];
    y[1] = (pmsm_real)y0[1];
    flush_run();
    pmsm_init(&bridge_state, x, P);
    pmsm_observe(&bridge_state, y);
    belief_out(xh, Ph);
}

/* the estimator's update with y (predicting with the last command); returns the NIS */
double bridge_observe(const double *y, double *xh, double *Ph)
{
    pmsm_real yy[2];
    double nis;
    yy[0] = (pmsm_real)y[0];
    yy[1] = (pmsm_real)y[1];
    nis = (double)pmsm_observe(&bridge_state, yy);
    if (!definite(bridge_state.Ph)) {
        steps_indefinite++;
        run_indefinite = 1;
    }
    belief_out(xh, Ph);
    return nis;
}

/* the command on the current belief, split as the engine splits pmsm_command: the controller's output (within
   its own voltage limit, as pmsm's controllers return it) goes to the engine, which applies the inverter's
   limit once more (pmsm.inverter.saturate); the library keeps that twice-limited command for its next
   prediction, as pmsm_command does. (Returning pmsm_command's output would have the engine limit it a third
   time, which now and then rounds the command differently in the last bit: the 1e-13 loss differences of
   gsf-load's closed loop, whose runs reach the limit most.) */
void bridge_command(double omega_ref, double *u)
{
    pmsm_real uu[2];
    ctrl_command(&bridge_state, (pmsm_real)omega_ref, uu);
    u[0] = (double)uu[0];
    u[1] = (double)uu[1];
    limit_u(&uu[0], &uu[1]);
    bridge_state.u[0] = uu[0];
    bridge_state.u[1] = uu[1];
}

/* a recorded run: rows of (y_alpha, y_beta, omega_ref) in, rows of (u_alpha, u_beta, xh (4), Ph (16)) out */
void bridge_replay(long n, const double *x0, const double *P0, const double *in, double *out)
{
    pmsm_real x[4], P[16], y[2], u[2], xh[4], Ph[16];
    long k;
    int i;
    for (i = 0; i < 4; i++) x[i] = (pmsm_real)x0[i];
    for (i = 0; i < 16; i++) P[i] = (pmsm_real)P0[i];
    pmsm_init(&bridge_state, x, P);
    for (k = 0; k < n; k++) {
        y[0] = (pmsm_real)in[3 * k];
        y[1] = (pmsm_real)in[3 * k + 1];
        pmsm_step(&bridge_state, y, (pmsm_real)in[3 * k + 2], u);
        pmsm_belief(&bridge_state, xh, Ph);
        out[22 * k] = (double)u[0];
        out[22 * k + 1] = (double)u[1];
        for (i = 0; i < 4; i++) out[22 * k + 2 + i] = (double)xh[i];
        for (i = 0; i < 16; i++) out[22 * k + 6 + i] = (double)Ph[i];
    }
}
