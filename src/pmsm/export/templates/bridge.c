/* bridge.c (host checks only, not part of the exported library): the library behind a double interface with
   one static state, for ctypes (pmsm.export.host): the closed loop around the project's plant and the replay
   of a recorded run. */
#include "pmsm_drive.h"

static pmsm_state bridge_state;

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
    belief_out(xh, Ph);
    return nis;
}

/* the command on the current belief, within the voltage limit */
void bridge_command(double omega_ref, double *u)
{
    pmsm_real uu[2];
    pmsm_command(&bridge_state, (pmsm_real)omega_ref, uu);
    u[0] = (double)uu[0];
    u[1] = (double)uu[1];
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
