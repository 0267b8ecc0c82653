/* example.c: runs the exported library over `y_alpha,y_beta,omega_ref` rows (CSV with that header) read on
   standard input and writes `u_alpha,u_beta,omega_hat,theta_hat` rows (%.17g): row k's command is computed
   after the update with y_k (no update at k = 0), as `pmsm simulate` orders its trajectory. The prior is the
   one baked into pmsm_drive.h (PMSM_PRIOR_X0, PMSM_PRIOR_P0). Exit code 2 on malformed input. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "pmsm_drive.h"

static pmsm_state state; /* static: the library allocates nothing */

int main(void)
{
    static const pmsm_real x0[4] = PMSM_PRIOR_X0;
    static const pmsm_real P0[16] = PMSM_PRIOR_P0;
    char line[512];
    unsigned long row = 0;
    if (!fgets(line, sizeof line, stdin) || strncmp(line, "y_alpha,y_beta,omega_ref", 24) != 0) {
        fprintf(stderr, "error: standard input must start with the header y_alpha,y_beta,omega_ref\n");
        return 2;
    }
    pmsm_init(&state, x0, P0);
    printf("u_alpha,u_beta,omega_hat,theta_hat\n");
    while (fgets(line, sizeof line, stdin)) {
        char *p = line, *end;
        double v[3];
        pmsm_real y[2], u[2], xh[4];
        int i;
        if (line[0] == '\n' || line[0] == '\0') continue;
        for (i = 0; i < 3; i++) {
            v[i] = strtod(p, &end);
            if (end == p) {
                fprintf(stderr, "error: row %lu: expected 3 numbers, got %s", row + 1, line);
                return 2;
            }
            p = end;
            if (i < 2) {
                if (*p != ',') {
                    fprintf(stderr, "error: row %lu: expected 3 comma-separated numbers\n", row + 1);
                    return 2;
                }
                p++;
            }
        }
        y[0] = (pmsm_real)v[0];
        y[1] = (pmsm_real)v[1];
        pmsm_step(&state, y, (pmsm_real)v[2], u);
        pmsm_belief(&state, xh, 0);
        printf("%.17g,%.17g,%.17g,%.17g\n", (double)u[0], (double)u[1], (double)xh[2], (double)xh[3]);
        row++;
    }
    return 0;
}
