/*
 * servogen host harness (see closed_loop.h).  Compiled with the generated
 * ISR: -DSG_PREFIX=<prefix> -DSG_HEADER="<prefix>.h".
 *
 * Timing of one sample k (computation delay d >= 1 samples):
 *   u_applied[k] = dac[k - d] * lsb + input disturbance[k]   (held over [kT, (k+1)T))
 *   y[k]         = C x[k] + D u_applied[k]                   (both plants, summed: Eq. 50)
 *   error[k]     = target[k] - y[k] + sensor noise[k]
 *   adc[k]       = clamp(floor(error[k] / lsb + 1/2))
 *   dac[k]       = ISR(adc[k], command code[k])
 *   x[k + 1]     = A x[k] + B u_applied[k]
 * which is exactly the loop C(z) z^-d P_zoh(z) that the design analyses.
 */
#include "closed_loop.h"

#include <math.h>
#include <stddef.h>

#include SG_HEADER

#define SG_CAT2(a, b) a##b
#define SG_CAT(a, b) SG_CAT2(a, b)
#define SG_FN(name) SG_CAT(SG_PREFIX, name)
#define SG_TYPE(name) SG_CAT(SG_PREFIX, name)

#define SG_MAX_STATES 64
#define SG_MAX_DELAY 16

static double sg_output(const sg_plant_t *p, const double *x, double u)
{
    double y = p->d * u;
    int i;
    for (i = 0; i < p->n; ++i) {
        y += p->c[i] * x[i];
    }
    return y;
}

static void sg_advance(const sg_plant_t *p, double *x, double u)
{
    double next[SG_MAX_STATES];
    int i;
    int j;
    for (i = 0; i < p->n; ++i) {
        double acc = p->b[i] * u;
        const double *row = p->a + (ptrdiff_t)i * p->n;
        for (j = 0; j < p->n; ++j) {
            acc += row[j] * x[j];
        }
        next[i] = acc;
    }
    for (i = 0; i < p->n; ++i) {
        x[i] = next[i];
    }
}

/* Round half up and clamp to a signed bits-wide code, without out-of-range conversions. */
static int16_t sg_quantize(double value, double lsb, int bits)
{
    double hi = ldexp(1.0, bits - 1) - 1.0;
    double lo = -ldexp(1.0, bits - 1);
    double code = floor(value / lsb + 0.5);
    if (!(code >= lo)) {   /* also catches NaN */
        code = lo;
    }
    if (code > hi) {
        code = hi;
    }
    return (int16_t)code;
}

int sg_closed_loop(const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                   const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out,
                   double *position_m, double *error_m)
{
    double xv[SG_MAX_STATES] = {0.0};
    double xp[SG_MAX_STATES] = {0.0};
    int16_t queue_v[SG_MAX_DELAY] = {0};
    int16_t queue_p[SG_MAX_DELAY] = {0};
    SG_TYPE(_state_t) state;
    SG_TYPE(_in_t) in;
    SG_TYPE(_out_t) out;
    long k;
    int head = 0;

    if (vcm->n > SG_MAX_STATES || pzt->n > SG_MAX_STATES || conv->delay < 1 || conv->delay > SG_MAX_DELAY) {
        return -1;
    }
    SG_FN(_init)(&state);
    for (k = 0; k < sig->n; ++k) {
        /* queue[head] holds dac[k - d]: written d samples ago */
        double uv = (double)queue_v[head] * conv->dac_lsb_vcm + sig->vcm_input[k];
        double up = (double)queue_p[head] * conv->dac_lsb_pzt + sig->pzt_input[k];
        double y = sg_output(vcm, xv, uv) + sg_output(pzt, xp, up);
        double e = sig->target_m[k] - y + sig->sensor_m[k];
        in.error = sg_quantize(e, conv->adc_lsb_m, conv->adc_bits);
        in.reference = sg_quantize(sig->command_m[k], conv->adc_lsb_m, conv->adc_bits);
        SG_FN(_step)(&state, &in, &out);
        isr_in[2 * k] = in.error;
        isr_in[2 * k + 1] = in.reference;
        isr_out[2 * k] = out.vcm;
        isr_out[2 * k + 1] = out.pzt;
        position_m[k] = y;
        error_m[k] = e;
        queue_v[head] = out.vcm;
        queue_p[head] = out.pzt;
        head = (head + 1) % conv->delay;
        sg_advance(vcm, xv, uv);
        sg_advance(pzt, xp, up);
    }
    return 0;
}

void sg_replay(long n, const int16_t *isr_in, int16_t *isr_out)
{
    SG_TYPE(_state_t) state;
    SG_TYPE(_in_t) in;
    SG_TYPE(_out_t) out;
    long k;
    SG_FN(_init)(&state);
    for (k = 0; k < n; ++k) {
        in.error = isr_in[2 * k];
        in.reference = isr_in[2 * k + 1];
        SG_FN(_step)(&state, &in, &out);
        isr_out[2 * k] = out.vcm;
        isr_out[2 * k + 1] = out.pzt;
    }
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
