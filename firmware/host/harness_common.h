/*
 * servogen host harness: what closed_loop.c and closed_loop_lanes.c share.  Host only.
 * Needs -DSG_PREFIX=<prefix> for SG_FN / SG_TYPE.
 */
#ifndef SERVOGEN_HARNESS_COMMON_H
#define SERVOGEN_HARNESS_COMMON_H

#include <math.h>

#include "closed_loop.h"

#define SG_CAT2(a, b) a##b
#define SG_CAT(a, b) SG_CAT2(a, b)
#define SG_FN(name) SG_CAT(SG_PREFIX, name)
#define SG_TYPE(name) SG_CAT(SG_PREFIX, name)

#define SG_MAX_STATES 64
#define SG_MAX_DELAY 16

/* The code range of a signed bits-wide converter: [-2^(bits-1), 2^(bits-1) - 1]. */
static inline double sg_code_lo(int bits)
{
    return -ldexp(1.0, bits - 1);
}

static inline double sg_code_hi(int bits)
{
    return ldexp(1.0, bits - 1) - 1.0;
}

/* Plant orders and delay within what the loops hold. */
static inline int sg_loop_valid(const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv)
{
    return vcm->n <= SG_MAX_STATES && pzt->n <= SG_MAX_STATES && conv->delay >= 1 && conv->delay <= SG_MAX_DELAY;
}

#endif /* SERVOGEN_HARNESS_COMMON_H */
