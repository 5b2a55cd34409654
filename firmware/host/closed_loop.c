/*
 * servogen host harness (see closed_loop.h).  Compiled with the generated
 * ISR: -DSG_PREFIX=<prefix> -DSG_HEADER="<prefix>.h".
 *
 * Timing of one sample k (computation delay d >= 1 samples):
 *   u_applied[k] = dac[k - d] * lsb + input disturbance[k]   (held over [kT, (k+1)T))
 *   y[k]         = C x[k] + D u_applied[k]                   (both plants, summed: Eq. 50)
 *   error[k]     = sensor gain * (target[k] - y[k]) + sensor noise[k]   (gain 1: the design's sensor)
 *   adc[k]       = clamp(floor(error[k] / lsb + 1/2))
 *   dac[k]       = ISR(adc[k], command code[k])
 *   x[k + 1]     = A x[k] + B u_applied[k]
 * which is exactly the loop C(z) z^-d P_zoh(z) that the design analyses.
 */
#include "closed_loop.h"
#include "harness_common.h"
#include "overflow_count.h"

#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

#include SG_HEADER

/* y = C x + D u.  Inlined with n a constant where sg_output and sg_advance dispatch, so
 * the loops unroll; the sums run in the same order whatever n is. */
static inline double sg_output_n(const sg_plant_t *p, const double *x, double u, int n)
{
    double y = p->d * u;
    int i;
    for (i = 0; i < n; ++i) {
        y += p->c[i] * x[i];
    }
    return y;
}

/* x <- A x + B u. */
static inline void sg_advance_n(const sg_plant_t *p, double *x, double u, int n)
{
    double next[SG_MAX_STATES];
    int i;
    int j;
    for (i = 0; i < n; ++i) {
        double acc = p->b[i] * u;
        const double *row = p->a + (ptrdiff_t)i * n;
        for (j = 0; j < n; ++j) {
            acc += row[j] * x[j];
        }
        next[i] = acc;
    }
    for (i = 0; i < n; ++i) {
        x[i] = next[i];
    }
}

static double sg_output(const sg_plant_t *p, const double *x, double u)
{
    switch (p->n) {
    case 2: return sg_output_n(p, x, u, 2);
    case 4: return sg_output_n(p, x, u, 4);
    case 6: return sg_output_n(p, x, u, 6);
    default: return sg_output_n(p, x, u, p->n);
    }
}

static void sg_advance(const sg_plant_t *p, double *x, double u)
{
    switch (p->n) {
    case 2: sg_advance_n(p, x, u, 2); break;
    case 4: sg_advance_n(p, x, u, 4); break;
    case 6: sg_advance_n(p, x, u, 6); break;
    default: sg_advance_n(p, x, u, p->n); break;
    }
}

/* Round half up and clamp to a signed code in [lo, hi], without out-of-range conversions:
 * floor(value / lsb + 1/2), clamped.  The floor is a truncation corrected by one below
 * zero (libm's floor is a call on baseline x86-64, twice a sample here). */
static int16_t sg_quantize(double value, double lsb, double lo, double hi)
{
    double t = value / lsb + 0.5;
    long code;
    if (!(t >= lo)) {   /* also catches NaN */
        return (int16_t)lo;
    }
    if (t >= hi + 1.0) {
        return (int16_t)hi;
    }
    code = (long)t;     /* lo <= t < hi + 1: in range of long */
    if ((double)code > t) {
        code -= 1;
    }
    return (int16_t)code;
}

/* One closed loop's float64 side: both plants' states and the DAC codes in flight. */
typedef struct {
    double xv[SG_MAX_STATES];
    double xp[SG_MAX_STATES];
    int16_t queue_v[SG_MAX_DELAY];
    int16_t queue_p[SG_MAX_DELAY];
    int head;
    double adc_lo;
    double adc_hi;
} sg_loop_t;

/* A loop at rest: plants at 0, nothing in flight. */
static void sg_loop_init(sg_loop_t *lp, const sg_converters_t *conv)
{
    memset(lp, 0, sizeof *lp);
    lp->adc_lo = sg_code_lo(conv->adc_bits);
    lp->adc_hi = sg_code_hi(conv->adc_bits);
}

/* Sample k of one closed loop (the timing in the file's comment); the ISR state is the caller's.
 * sg_closed_loop and sg_closed_loop_batch both step through here, so a plant's result is the same
 * whichever runs it. */
static inline void sg_loop_step(sg_loop_t *lp, SG_TYPE(_state_t) *state, const sg_plant_t *vcm,
                                const sg_plant_t *pzt, const sg_converters_t *conv, const sg_signals_t *sig,
                                long k, int16_t *isr_in, int16_t *isr_out, double *position_m, double *error_m,
                                uint16_t *status)
{
    SG_TYPE(_in_t) in;
    SG_TYPE(_out_t) out;
    /* queue[head] holds dac[k - d]: written d samples ago */
    double uv = (double)lp->queue_v[lp->head] * conv->dac_lsb_vcm + sig->vcm_input[k];
    double up = (double)lp->queue_p[lp->head] * conv->dac_lsb_pzt + sig->pzt_input[k];
    double y = sg_output(vcm, lp->xv, uv) + sg_output(pzt, lp->xp, up);
    double e = conv->sensor_gain * (sig->target_m[k] - y) + sig->sensor_m[k];
    in.error = sg_quantize(e, conv->adc_lsb_m, lp->adc_lo, lp->adc_hi);
    in.reference = sg_quantize(sig->command_m[k], conv->adc_lsb_m, lp->adc_lo, lp->adc_hi);
    SG_FN(_step)(state, &in, &out);
    isr_in[2 * k] = in.error;
    isr_in[2 * k + 1] = in.reference;
    isr_out[2 * k] = out.vcm;
    isr_out[2 * k + 1] = out.pzt;
    position_m[k] = y;
    error_m[k] = e;
    if (status != NULL) {
        status[k] = out.status;
    }
    lp->queue_v[lp->head] = out.vcm;
    lp->queue_p[lp->head] = out.pzt;
    lp->head = lp->head + 1 == conv->delay ? 0 : lp->head + 1;
    sg_advance(vcm, lp->xv, uv);
    sg_advance(pzt, lp->xp, up);
}

int sg_closed_loop(const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                   const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out,
                   double *position_m, double *error_m)
{
    sg_loop_t lp;
    SG_TYPE(_state_t) state;
    long k;

    if (!sg_loop_valid(vcm, pzt, conv)) {
        return -1;
    }
    sg_loop_init(&lp, conv);
    SG_FN(_init)(&state);
    for (k = 0; k < sig->n; ++k) {
        sg_loop_step(&lp, &state, vcm, pzt, conv, sig, k, isr_in, isr_out, position_m, error_m, NULL);
    }
    return 0;
}

int sg_closed_loop_batch(int count, const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m, uint16_t *status, unsigned long *overflows)
{
    sg_loop_t *loops;
    SG_TYPE(_state_t) *states;
    long k;
    int j;
    const long n = sig->n;

    if (count < 1) {
        return -1;
    }
    for (j = 0; j < count; ++j) {
        if (!sg_loop_valid(&vcm[j], &pzt[j], &conv[j])) {
            return -1;
        }
    }
    loops = (sg_loop_t *)malloc((size_t)count * sizeof *loops);
    states = (SG_TYPE(_state_t) *)malloc((size_t)count * sizeof *states);
    if (loops == NULL || states == NULL) {
        free(loops);
        free(states);
        return -2;
    }
    for (j = 0; j < count; ++j) {
        sg_loop_init(&loops[j], &conv[j]);
        SG_FN(_init)(&states[j]);
        if (overflows != NULL) {
            overflows[j] = 0;
        }
    }
    for (k = 0; k < n; ++k) {
        for (j = 0; j < count; ++j) {
            const ptrdiff_t off = (ptrdiff_t)j * n;
            const unsigned long before = sg_overflows;
            sg_loop_step(&loops[j], &states[j], &vcm[j], &pzt[j], &conv[j], sig, k, isr_in + 2 * off,
                         isr_out + 2 * off, position_m + off, error_m + off, status != NULL ? status + off : NULL);
            if (overflows != NULL) {
                overflows[j] += sg_overflows - before;
            }
        }
    }
    free(loops);
    free(states);
    return 0;
}

#define SG_MAX_CONTROLLER_STATES 256

int sg_closed_loop_float(const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, const sg_float_controller_t *ctrl, int dac_bits_vcm,
                         int dac_bits_pzt, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m)
{
    double xv[SG_MAX_STATES] = {0.0};
    double xp[SG_MAX_STATES] = {0.0};
    double xc[SG_MAX_CONTROLLER_STATES] = {0.0};
    double next[SG_MAX_CONTROLLER_STATES];
    int16_t queue_v[SG_MAX_DELAY] = {0};
    int16_t queue_p[SG_MAX_DELAY] = {0};
    long k;
    int head = 0;
    const double adc_lo = sg_code_lo(conv->adc_bits);
    const double adc_hi = sg_code_hi(conv->adc_bits);
    int i;
    int j;
    const int nc = ctrl->n;

    if (vcm->n > SG_MAX_STATES || pzt->n > SG_MAX_STATES || nc > SG_MAX_CONTROLLER_STATES
        || conv->delay < 1 || conv->delay > SG_MAX_DELAY) {
        return -1;
    }
    for (k = 0; k < sig->n; ++k) {
        double uv = (double)queue_v[head] * conv->dac_lsb_vcm + sig->vcm_input[k];
        double up = (double)queue_p[head] * conv->dac_lsb_pzt + sig->pzt_input[k];
        double y = sg_output(vcm, xv, uv) + sg_output(pzt, xp, up);
        double e = conv->sensor_gain * (sig->target_m[k] - y) + sig->sensor_m[k];
        int16_t e_code = sg_quantize(e, conv->adc_lsb_m, adc_lo, adc_hi);
        int16_t r_code = sg_quantize(sig->command_m[k], conv->adc_lsb_m, adc_lo, adc_hi);
        double in0 = (double)e_code * conv->adc_lsb_m;
        double in1 = (double)r_code * conv->adc_lsb_m;
        double out0 = ctrl->d[0] * in0 + ctrl->d[1] * in1;
        double out1 = ctrl->d[2] * in0 + ctrl->d[3] * in1;
        for (i = 0; i < nc; ++i) {
            out0 += ctrl->c[i] * xc[i];
            out1 += ctrl->c[nc + i] * xc[i];
        }
        for (i = 0; i < nc; ++i) {
            double acc = ctrl->b[2 * i] * in0 + ctrl->b[2 * i + 1] * in1;
            const double *row = ctrl->a + (ptrdiff_t)i * nc;
            for (j = 0; j < nc; ++j) {
                acc += row[j] * xc[j];
            }
            next[i] = acc;
        }
        for (i = 0; i < nc; ++i) {
            xc[i] = next[i];
        }
        isr_in[2 * k] = e_code;
        isr_in[2 * k + 1] = r_code;
        isr_out[2 * k] = sg_quantize(out0, conv->dac_lsb_vcm, sg_code_lo(dac_bits_vcm), sg_code_hi(dac_bits_vcm));
        isr_out[2 * k + 1] = sg_quantize(out1, conv->dac_lsb_pzt, sg_code_lo(dac_bits_pzt), sg_code_hi(dac_bits_pzt));
        position_m[k] = y;
        error_m[k] = e;
        queue_v[head] = isr_out[2 * k];
        queue_p[head] = isr_out[2 * k + 1];
        head = head + 1 == conv->delay ? 0 : head + 1;
        sg_advance(vcm, xv, uv);
        sg_advance(pzt, xp, up);
    }
    return 0;
}

unsigned long sg_state_size(void)
{
    return (unsigned long)sizeof(SG_TYPE(_state_t));
}

void sg_state_init(unsigned char *state)
{
    SG_TYPE(_state_t) st;
    SG_FN(_init)(&st);
    memcpy(state, &st, sizeof st);
}

void sg_replay_from(unsigned char *state, long n, const int16_t *isr_in, int16_t *isr_out, unsigned char *states)
{
    SG_TYPE(_state_t) st;
    SG_TYPE(_in_t) in;
    SG_TYPE(_out_t) out;
    long k;
    memcpy(&st, state, sizeof st);
    for (k = 0; k < n; ++k) {
        in.error = isr_in[2 * k];
        in.reference = isr_in[2 * k + 1];
        SG_FN(_step)(&st, &in, &out);
        isr_out[2 * k] = out.vcm;
        isr_out[2 * k + 1] = out.pzt;
        if (states != NULL) {
            memcpy(states + (size_t)k * sizeof st, &st, sizeof st);
        }
    }
    memcpy(state, &st, sizeof st);
}

void sg_state_reset(unsigned char *state)
{
    SG_TYPE(_state_t) st;
    memcpy(&st, state, sizeof st);
    SG_FN(_reset)(&st);
    memcpy(state, &st, sizeof st);
}

void sg_replay_status(long n, const int16_t *isr_in, uint16_t *status)
{
    SG_TYPE(_state_t) st;
    SG_TYPE(_in_t) in;
    SG_TYPE(_out_t) out;
    long k;
    SG_FN(_init)(&st);
    for (k = 0; k < n; ++k) {
        in.error = isr_in[2 * k];
        in.reference = isr_in[2 * k + 1];
        SG_FN(_step)(&st, &in, &out);
        status[k] = out.status;
    }
}

void sg_replay(long n, const int16_t *isr_in, int16_t *isr_out)
{
    unsigned char state[sizeof(SG_TYPE(_state_t))];
    sg_state_init(state);
    sg_replay_from(state, n, isr_in, isr_out, NULL);
}

int sg_plant_run(const sg_plant_t *p, long n, const double *u, double *y)
{
    double x[SG_MAX_STATES] = {0.0};
    long k;
    if (p->n > SG_MAX_STATES) {
        return -1;
    }
    for (k = 0; k < n; ++k) {
        y[k] = sg_output(p, x, u[k]);
        sg_advance(p, x, u[k]);
    }
    return 0;
}
