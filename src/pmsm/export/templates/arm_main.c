/* arm_main.c: the Cortex-M4F image run under qemu-system-arm (mps2-an386, semihosting). It runs the library
   (float32) over the bundled recorded input (recorded_input.h), prints each step's outputs as IEEE-754 bit
   patterns (exact, no printf needed), and the SysTick counts that give the instructions per step (qemu's
   -icount makes the virtual clock advance a fixed time per instruction; a loop of known length calibrates the
   ticks per instruction). */
#include <stdint.h>

#include "pmsm_drive.h"
#include "recorded_input.h"

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define CALIB_LOOPS 200000u

static pmsm_state state;

static void semihost(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
}

static void put(const char *s) { semihost(0x04u, s); } /* SYS_WRITE0 */

static char *hex32(char *p, uint32_t v)
{
    int i;
    for (i = 7; i >= 0; i--) *p++ = "0123456789abcdef"[(v >> (4 * i)) & 0xFu];
    return p;
}

static char *dec(char *p, uint32_t v)
{
    char t[12];
    int n = 0;
    do {
        t[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (n) *p++ = t[--n];
    return p;
}

static uint32_t bits(float f)
{
    union {
        float f;
        uint32_t u;
    } c;
    c.f = f;
    return c.u;
}

/* SysTick counts down from 0xFFFFFF: the ticks between two readings */
static uint32_t since(uint32_t start, uint32_t now) { return (start - now) & 0xFFFFFFu; }

/* 2 instructions per iteration (subs, bne) */
static void calib_loop(uint32_t n)
{
    __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
}

int main(void)
{
    static const pmsm_real x0[4] = PMSM_PRIOR_X0;
    static const pmsm_real P0[16] = PMSM_PRIOR_P0;
    static char line[64];
    uint32_t total = 0, worst = 0, overhead = 0, calib, t0, t1, k;
    char *p;
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
    t0 = SYST_CVR;
    calib_loop(CALIB_LOOPS);
    calib = since(t0, SYST_CVR);
    pmsm_init(&state, x0, P0);
    for (k = 0; k < RECORDED_ROWS; k++) {
        pmsm_real y[2], u[2], xh[4];
        y[0] = recorded_input[k][0];
        y[1] = recorded_input[k][1];
        t0 = SYST_CVR;
        t1 = SYST_CVR;
        overhead += since(t0, t1);
        t0 = SYST_CVR;
        pmsm_step(&state, y, recorded_input[k][2], u);
        t1 = SYST_CVR;
        total += since(t0, t1);
        if (since(t0, t1) > worst) worst = since(t0, t1);
        pmsm_belief(&state, xh, 0);
        p = line;
        *p++ = 'h';
        *p++ = ' ';
        p = hex32(p, bits(u[0]));
        *p++ = ' ';
        p = hex32(p, bits(u[1]));
        *p++ = ' ';
        p = hex32(p, bits(xh[2]));
        *p++ = ' ';
        p = hex32(p, bits(xh[3]));
        *p++ = '\n';
        *p = '\0';
        put(line);
    }
    {
        static char tail[160];
        p = tail;
        {
            const char *w[] = {"ticks ", " steps ", " calib_ticks ", " calib_insns ", " overhead_ticks ", " state_bytes ", " worst_ticks "};
            uint32_t v[7];
            int i;
            const char *q;
            v[0] = total;
            v[1] = RECORDED_ROWS;
            v[2] = calib;
            v[3] = 2u * CALIB_LOOPS;
            v[4] = overhead;
            v[5] = (uint32_t)sizeof(pmsm_state);
            v[6] = worst;
            for (i = 0; i < 7; i++) {
                for (q = w[i]; *q; q++) *p++ = *q;
                p = dec(p, v[i]);
            }
            *p++ = '\n';
            *p = '\0';
        }
        put(tail);
    }
    return 0;
}
