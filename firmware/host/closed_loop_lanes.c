/*
 * servogen host harness: sg_closed_loop_lanes (see closed_loop.h), the batched closed loop with
 * SG_LANES plants and servos per step, structure of arrays, so that gcc vectorises across plants.
 * Compiled with the lane-parallel ISR that codegen/harness/lanes.py derives from the generated one
 * (-DSG_LANES_HEADER="<prefix>_lanes.h"), or, when that derivation does not apply, with
 * -DSG_NO_LANES (the function then returns -3 and the caller steps sg_closed_loop_batch).
 *
 * Every lane computes what sg_loop_step (closed_loop.c) computes for its plant, in the same order
 * of operations (sums of products term by term, no contraction: -std=c99), so the records are bit
 * for bit those of sg_closed_loop (a test).  The ISR is integer arithmetic: vectorised, the same
 * integers.
 */
#include "closed_loop.h"

#include <stddef.h>
#include <stdlib.h>

#ifdef SG_NO_LANES

int sg_lanes(void)
{
    return 0;
}

int sg_closed_loop_lanes(int count, const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m, uint16_t *status)
{
    (void)count, (void)vcm, (void)pzt, (void)conv, (void)sig;
    (void)isr_in, (void)isr_out, (void)position_m, (void)error_m, (void)status;
    return -3;
}

#else

#include "harness_common.h"

#include SG_LANES_HEADER

#define L SG_LANES

/* One plant of every lane: its matrices and state, lane innermost. */
typedef struct {
    int n;
    double *a;     /* a[(i * n + j) * L + l] */
    double *b;     /* b[i * L + l] */
    double *c;     /* c[i * L + l] */
    double d[L];
    double *x;     /* x[i * L + l] */
    double *next;
} sg_lane_plant_t;

static int sg_lane_plant_alloc(sg_lane_plant_t *p, int n)
{
    const size_t nn = (size_t)n;
    p->n = n;
    p->a = (double *)calloc(nn * nn * L + 1u, sizeof(double));
    p->b = (double *)calloc(nn * L + 1u, sizeof(double));
    p->c = (double *)calloc(nn * L + 1u, sizeof(double));
    p->x = (double *)calloc(nn * L + 1u, sizeof(double));
    p->next = (double *)calloc(nn * L + 1u, sizeof(double));
    return p->a != NULL && p->b != NULL && p->c != NULL && p->x != NULL && p->next != NULL;
}

static void sg_lane_plant_free(sg_lane_plant_t *p)
{
    free(p->a);
    free(p->b);
    free(p->c);
    free(p->x);
    free(p->next);
}

/* Lane l <- plant src (the lanes past count repeat the last plant; their records are dropped). */
static void sg_lane_plant_load(sg_lane_plant_t *p, unsigned l, const sg_plant_t *src)
{
    const int n = p->n;
    int i;
    int j;
    for (i = 0; i < n; ++i) {
        for (j = 0; j < n; ++j) {
            p->a[((size_t)i * (size_t)n + (size_t)j) * L + l] = src->a[(ptrdiff_t)i * n + j];
        }
        p->b[(size_t)i * L + l] = src->b[i];
        p->c[(size_t)i * L + l] = src->c[i];
        p->x[(size_t)i * L + l] = 0.0;
    }
    p->d[l] = src->d;
}

/* y[l] = D u[l] + sum_i C_i x_i (sg_output_n's order).  Inlined with n a constant where
 * sg_lane_output dispatches, so that only the loops over the lanes remain. */
static inline void sg_lane_output_n(const sg_lane_plant_t *restrict p, const double *restrict u,
                                    double *restrict y, int n)
{
    unsigned l;
    int i;
    for (l = 0u; l < L; ++l) {
        y[l] = p->d[l] * u[l];
    }
    for (i = 0; i < n; ++i) {
        const double *restrict c = p->c + (size_t)i * L;
        const double *restrict x = p->x + (size_t)i * L;
        for (l = 0u; l < L; ++l) {
            y[l] += c[l] * x[l];
        }
    }
}

/* x <- A x + B u (sg_advance_n's order: acc = b_i u, then + a_ij x_j for j ascending).  The sums
 * are kept in a local array, so that gcc sees no aliasing between them and the matrices. */
static inline void sg_lane_advance_n(sg_lane_plant_t *p, const double *restrict u, int n)
{
    const double *restrict x = p->x;
    double *restrict next = p->next;
    unsigned l;
    int i;
    int j;
    for (i = 0; i < n; ++i) {
        const double *restrict b = p->b + (size_t)i * L;
        double acc[L];
        for (l = 0u; l < L; ++l) {
            acc[l] = b[l] * u[l];
        }
        for (j = 0; j < n; ++j) {
            const double *restrict a = p->a + ((size_t)i * (size_t)n + (size_t)j) * L;
            const double *restrict xj = x + (size_t)j * L;
            for (l = 0u; l < L; ++l) {
                acc[l] += a[l] * xj[l];
            }
        }
        for (l = 0u; l < L; ++l) {
            next[(size_t)i * L + l] = acc[l];
        }
    }
    p->next = p->x;
    p->x = next;
}

static void sg_lane_output(const sg_lane_plant_t *p, const double *u, double *y)
{
    switch (p->n) {
    case 2: sg_lane_output_n(p, u, y, 2); break;
    case 4: sg_lane_output_n(p, u, y, 4); break;
    case 6: sg_lane_output_n(p, u, y, 6); break;
    default: sg_lane_output_n(p, u, y, p->n); break;
    }
}

static void sg_lane_advance(sg_lane_plant_t *p, const double *u)
{
    switch (p->n) {
    case 2: sg_lane_advance_n(p, u, 2); break;
    case 4: sg_lane_advance_n(p, u, 4); break;
    case 6: sg_lane_advance_n(p, u, 6); break;
    default: sg_lane_advance_n(p, u, p->n); break;
    }
}

/* sg_quantize (closed_loop.c) without branches: floor(value / lsb + 1/2), clamped to [lo, hi];
 * NaN gives lo.  The same codes for every value. */
static inline int16_t sg_lane_quantize(double value, double lsb, double lo, double hi)
{
    double t = value / lsb + 0.5;
    long code;
    t = (t >= lo) ? t : lo;
    t = (t >= hi + 1.0) ? hi : t;
    code = (long)t;
    code -= ((double)code > t) ? 1L : 0L;
    return (int16_t)code;
}

/* Lanes [first, first + L) of the batch (those past count repeat plant count - 1; their records are
 * not written). */
static int sg_lane_group(int first, int count, const sg_plant_t *vcm, const sg_plant_t *pzt,
                         const sg_converters_t *conv, const sg_signals_t *sig, int16_t *isr_in,
                         int16_t *isr_out, double *position_m, double *error_m, uint16_t *status,
                         SG_TYPE(_lanes_state_t) *state)
{
    const unsigned active = count - first < (int)L ? (unsigned)(count - first) : L;
    sg_lane_plant_t pv;
    sg_lane_plant_t pp;
    SG_TYPE(_in_t) in[L];
    SG_TYPE(_out_t) out[L];
    int16_t queue_v[SG_MAX_DELAY][L];   /* queue_v[i][l]: lane l's DAC codes in flight */
    int16_t queue_p[SG_MAX_DELAY][L];
    int head[L];
    int delay[L];
    int same_delay = 1;                 /* every lane's delay is lane 0's: one head for all */
    double lsb_v[L], lsb_p[L], lsb_adc[L], gain[L], adc_lo[L], adc_hi[L];
    double uv[L], up[L], yv[L], yp[L], e[L];
    const long n = sig->n;
    unsigned l;
    long k;
    int ok;

    ok = sg_lane_plant_alloc(&pv, vcm[first].n) & sg_lane_plant_alloc(&pp, pzt[first].n);
    if (!ok) {
        sg_lane_plant_free(&pv);
        sg_lane_plant_free(&pp);
        return -2;
    }
    for (l = 0u; l < L; ++l) {
        const int j = first + (int)l < count ? first + (int)l : count - 1;
        sg_lane_plant_load(&pv, l, &vcm[j]);
        sg_lane_plant_load(&pp, l, &pzt[j]);
        lsb_v[l] = conv[j].dac_lsb_vcm;
        lsb_p[l] = conv[j].dac_lsb_pzt;
        lsb_adc[l] = conv[j].adc_lsb_m;
        gain[l] = conv[j].sensor_gain;
        adc_lo[l] = sg_code_lo(conv[j].adc_bits);
        adc_hi[l] = sg_code_hi(conv[j].adc_bits);
        delay[l] = conv[j].delay;
        same_delay = same_delay && delay[l] == delay[0];
        head[l] = 0;
        for (k = 0; k < SG_MAX_DELAY; ++k) {
            queue_v[k][l] = 0;
            queue_p[k][l] = 0;
        }
    }
    SG_FN(_lanes_init)(state);
    for (k = 0; k < n; ++k) {
        const double vin = sig->vcm_input[k];
        const double pin = sig->pzt_input[k];
        const double target = sig->target_m[k];
        const double sensor = sig->sensor_m[k];
        const double command = sig->command_m[k];
        if (same_delay) {
            const int16_t *restrict qv = queue_v[head[0]];
            const int16_t *restrict qp = queue_p[head[0]];
            for (l = 0u; l < L; ++l) {
                uv[l] = (double)qv[l] * lsb_v[l] + vin;
                up[l] = (double)qp[l] * lsb_p[l] + pin;
            }
        } else {
            for (l = 0u; l < L; ++l) {
                uv[l] = (double)queue_v[head[l]][l] * lsb_v[l] + vin;
                up[l] = (double)queue_p[head[l]][l] * lsb_p[l] + pin;
            }
        }
        sg_lane_output(&pv, uv, yv);
        sg_lane_output(&pp, up, yp);
        for (l = 0u; l < L; ++l) {
            yv[l] = yv[l] + yp[l];
            e[l] = gain[l] * (target - yv[l]) + sensor;
            in[l].error = sg_lane_quantize(e[l], lsb_adc[l], adc_lo[l], adc_hi[l]);
            in[l].reference = sg_lane_quantize(command, lsb_adc[l], adc_lo[l], adc_hi[l]);
        }
        SG_FN(_lanes_step)(state, in, out);
        {   /* sample k of the active lanes' plants: contiguous, sample-major */
            const ptrdiff_t row = (ptrdiff_t)k * count + first;
            int16_t *restrict codes_in = isr_in + 2 * row;
            int16_t *restrict codes_out = isr_out + 2 * row;
            double *restrict pos = position_m + row;
            double *restrict err = error_m + row;
            for (l = 0u; l < active; ++l) {
                codes_in[2 * l] = in[l].error;
                codes_in[2 * l + 1] = in[l].reference;
                codes_out[2 * l] = out[l].vcm;
                codes_out[2 * l + 1] = out[l].pzt;
                pos[l] = yv[l];
                err[l] = e[l];
            }
            if (status != NULL) {
                uint16_t *restrict st = status + row;
                for (l = 0u; l < active; ++l) {
                    st[l] = out[l].status;
                }
            }
        }
        if (same_delay) {
            int16_t *restrict qv = queue_v[head[0]];
            int16_t *restrict qp = queue_p[head[0]];
            const int next = head[0] + 1 == delay[0] ? 0 : head[0] + 1;
            for (l = 0u; l < L; ++l) {
                qv[l] = out[l].vcm;
                qp[l] = out[l].pzt;
                head[l] = next;
            }
        } else {
            for (l = 0u; l < L; ++l) {
                queue_v[head[l]][l] = out[l].vcm;
                queue_p[head[l]][l] = out[l].pzt;
                head[l] = head[l] + 1 == delay[l] ? 0 : head[l] + 1;
            }
        }
        sg_lane_advance(&pv, uv);
        sg_lane_advance(&pp, up);
    }
    sg_lane_plant_free(&pv);
    sg_lane_plant_free(&pp);
    return 0;
}

int sg_lanes(void)
{
    return (int)L;
}

int sg_closed_loop_lanes(int count, const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m, uint16_t *status)
{
    SG_TYPE(_lanes_state_t) *state;
    int first;
    int j;
    int rc = 0;

    if (count < 1) {
        return -1;
    }
    for (j = 0; j < count; ++j) {
        if (!sg_loop_valid(&vcm[j], &pzt[j], &conv[j])) {
            return -1;
        }
        if (vcm[j].n != vcm[0].n || pzt[j].n != pzt[0].n) {
            return -3;   /* plants of different orders: the caller steps sg_closed_loop_batch */
        }
    }
    state = (SG_TYPE(_lanes_state_t) *)malloc(sizeof *state);
    if (state == NULL) {
        return -2;
    }
    for (first = 0; first < count && rc == 0; first += (int)L) {
        rc = sg_lane_group(first, count, vcm, pzt, conv, sig, isr_in, isr_out, position_m, error_m, status,
                           state);
    }
    free(state);
    return rc;
}

#endif /* SG_NO_LANES */
