/* compare.c (host tool): compares two output files of u_alpha,u_beta,omega_hat,theta_hat rows, either CSV
   (%.17g, the host example) or the emulated image's hex words (IEEE-754 single bits), and prints the largest
   difference relative to each column's largest magnitude; exit code 1 beyond the tolerance (argument 3).
   With the image's output it also prints `instructions per step: N` from the image's SysTick counts. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAXROWS 200000

static double a[MAXROWS][4], b[MAXROWS][4];
static double ticks = -1, steps = 0, calib_ticks = 0, calib_insns = 0, overhead_ticks = 0, state_bytes = 0, worst_ticks = 0;

static long read_rows(const char *path, double (*out)[4])
{
    char line[512];
    long n = 0;
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "error: cannot read %s\n", path);
        exit(2);
    }
    while (fgets(line, sizeof line, f) && n < MAXROWS) {
        if (line[0] == 'u' || line[0] == '\n') continue; /* header */
        if (strncmp(line, "ticks", 5) == 0) {
            sscanf(line, "ticks %lf steps %lf calib_ticks %lf calib_insns %lf overhead_ticks %lf state_bytes %lf worst_ticks %lf",
                   &ticks, &steps, &calib_ticks, &calib_insns, &overhead_ticks, &state_bytes, &worst_ticks);
            continue;
        }
        if (line[0] == 'h') { /* h XXXXXXXX XXXXXXXX XXXXXXXX XXXXXXXX: single-precision bit patterns */
            unsigned long w[4];
            int i;
            if (sscanf(line + 1, "%lx %lx %lx %lx", &w[0], &w[1], &w[2], &w[3]) != 4) continue;
            for (i = 0; i < 4; i++) {
                uint32_t bits = (uint32_t)w[i];
                float v;
                memcpy(&v, &bits, sizeof v);
                out[n][i] = v;
            }
            n++;
            continue;
        }
        if (sscanf(line, "%lf,%lf,%lf,%lf", &out[n][0], &out[n][1], &out[n][2], &out[n][3]) == 4) n++;
    }
    fclose(f);
    return n;
}

int main(int argc, char **argv)
{
    static const char *names[4] = {"u_alpha", "u_beta", "omega_hat", "theta_hat"};
    long na, nb, k;
    int j, bad = 0;
    double tol;
    if (argc != 4) {
        fprintf(stderr, "usage: compare A B TOLERANCE\n");
        return 2;
    }
    tol = atof(argv[3]);
    na = read_rows(argv[1], a);
    nb = read_rows(argv[2], b);
    if (na != nb || na == 0) {
        fprintf(stderr, "error: %s has %ld rows, %s has %ld\n", argv[1], na, argv[2], nb);
        return 1;
    }
    for (j = 0; j < 4; j++) {
        double scale = 0, worst = 0;
        for (k = 0; k < na; k++) scale = fmax(scale, fabs(a[k][j]));
        for (k = 0; k < na; k++) worst = fmax(worst, fabs(a[k][j] - b[k][j]));
        printf("%-9s max |difference| %.3g, relative to the column's largest %.3g: %.3g\n", names[j], worst, scale,
               scale > 0 ? worst / scale : worst);
        if (!(worst <= tol * (scale > 0 ? scale : 1))) bad = 1;
    }
    printf("%ld rows, tolerance %g relative: %s\n", na, tol, bad ? "FAIL" : "ok");
    if (ticks >= 0 && steps > 0 && calib_ticks > 0) {
        printf("instructions per step: %.0f\n", (ticks - overhead_ticks) / steps * calib_insns / calib_ticks);
        printf("most instructions in one step: %.0f\n", (worst_ticks - overhead_ticks / steps) * calib_insns / calib_ticks);
        printf("state: %.0f bytes\n", state_bytes);
    }
    return bad;
}
