/* --- core: angle wrapping, the voltage limit, the 2x2 inverse (pmsm.model.transforms, pmsm.truth.inverter, pmsm.numerics.linalg) --- */

static pmsm_real wrap_angle(pmsm_real th)
{
    pmsm_real r;
    if (-PMSM_PI < th && th <= PMSM_PI) return th;
    r = PMSM_FMOD(th, PMSM_TWO_PI);
    if (r > PMSM_PI) r -= PMSM_TWO_PI;
    else if (r <= -PMSM_PI) r += PMSM_TWO_PI;
    return r;
}

/* The inverter's voltage limit (pmsm.truth.inverter.limit): the box clips each axis, the circle keeps u's direction. */
static void limit_u(pmsm_real *ua, pmsm_real *ub)
{
    const pmsm_real m = U_MAX;
#if LIMIT_BOX
    *ua = *ua < -m ? -m : (*ua > m ? m : *ua);
    *ub = *ub < -m ? -m : (*ub > m ? m : *ub);
#else
    pmsm_real r2 = *ua * *ua + *ub * *ub;
    if (r2 > m * m) {
        pmsm_real f = m / PMSM_SQRT(r2);
        *ua = *ua * f;
        *ub = *ub * f;
    }
#endif
}

/* Inverse of [[a, b], [c, d]] (pmsm.numerics.linalg.inv2). */
static void inv2(pmsm_real a, pmsm_real b, pmsm_real c, pmsm_real d, pmsm_real out[4])
{
    pmsm_real det = a * d - b * c;
    pmsm_real r = K(1.0) / det;
    out[0] = d * r;
    out[1] = -b * r;
    out[2] = -c * r;
    out[3] = a * r;
}
