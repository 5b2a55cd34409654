/*
 * servogen host harness: the generated ISR in closed loop with a float64
 * reference plant.  Host-only (uses double and libm); never built for the MCU.
 */
#ifndef SERVOGEN_CLOSED_LOOP_H
#define SERVOGEN_CLOSED_LOOP_H

#include <stdint.h>

/* A discrete state-space plant x+ = A x + B u, y = C x + D u (row-major A). */
typedef struct {
    int n;
    const double *a;
    const double *b;
    const double *c;
    double d;
} sg_plant_t;

/* Signals of one scenario, each of length n (see codegen/verify/scenarios.py). */
typedef struct {
    long n;
    const double *target_m;    /* disc surface position the spot must follow */
    const double *command_m;   /* known command: also fed to in->reference */
    const double *vcm_input;   /* additive disturbance at the VCM input */
    const double *pzt_input;   /* additive disturbance at the PZT input */
    const double *sensor_m;    /* additive focus-error sensor noise */
} sg_signals_t;

typedef struct {
    double adc_lsb_m;
    int adc_bits;
    double dac_lsb_vcm;
    double dac_lsb_pzt;
    int delay;                 /* computation delay, samples (1..16) */
    double sensor_gain;        /* focus-error sensor gain against the design's (1.0: as designed) */
} sg_converters_t;

/*
 * Run the closed loop for sig->n samples from rest (servo_init, plant at 0).
 * Records the ISR's inputs (error, reference codes) and outputs (vcm, pzt
 * codes), each as n x 2 int16, and the spot position and focus error (m).
 * Returns 0, or -1 for invalid arguments.
 */
int sg_closed_loop(const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                   const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out,
                   double *position_m, double *error_m);

/*
 * count independent closed loops over the same signals, stepped together sample by sample: plant j
 * is vcm[j], pzt[j] with conv[j] and its own ISR state (servo_init), so one loop's ISR latency
 * overlaps the others'.  Plant j's records start at j * n (its codes at 2 * j * n).  Bit for bit
 * what sg_closed_loop gives for each alone; status (n per plant, NULL for none) gets each call's
 * out.status, and overflows (count per plant, NULL for none) the signed overflows its ISR calls
 * committed (counted only in a harness built with the overflow check, overflow_count.c).  Returns 0, -1 for invalid arguments, -2 out of memory.
 */
int sg_closed_loop_batch(int count, const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m, uint16_t *status, unsigned long *overflows);

/*
 * sg_closed_loop_batch's records, stepped SG_LANES plants at a time by the lane-parallel ISR
 * (closed_loop_lanes.c; vectorised across plants).  Bit for bit the same records, but sample-major:
 * plant j's sample k is at k * count + j (its codes at 2 * (k * count + j)).  Every vcm[j]
 * (and every pzt[j]) must have the same order.  Returns 0, -1 for invalid arguments, -2 out of
 * memory, -3 when this harness has no lane ISR or the orders differ (use sg_closed_loop_batch).
 */
int sg_closed_loop_lanes(int count, const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m, uint16_t *status);

/* The lanes sg_closed_loop_lanes steps at once (SG_LANES), or 0 in a harness without the lane ISR. */
int sg_lanes(void);

/* A float64 comparison controller: x+ = A x + B [e; r], [u_vcm; u_pzt] = C x + D [e; r]
 * (SI: inputs in m, outputs in the plants' input units; row-major A, B n x 2, C 2 x n, D 2 x 2). */
typedef struct {
    int n;
    const double *a;
    const double *b;
    const double *c;
    const double *d;
} sg_float_controller_t;

/* The same closed loop with a float controller instead of the ISR: the same ADC
 * and DAC quantisation (half up), saturation and delay.  Returns 0, or -1. */
int sg_closed_loop_float(const sg_plant_t *vcm, const sg_plant_t *pzt, const sg_converters_t *conv,
                         const sg_signals_t *sig, const sg_float_controller_t *ctrl, int dac_bits_vcm,
                         int dac_bits_pzt, int16_t *isr_in, int16_t *isr_out, double *position_m,
                         double *error_m);

/* Replay recorded ISR inputs (n x 2) open loop; writes outputs (n x 2). */
void sg_replay(long n, const int16_t *isr_in, int16_t *isr_out);

/* sizeof the generated state struct, in bytes. */
unsigned long sg_state_size(void);

/* The state struct reset by servo_init, copied into state (sg_state_size() bytes). */
void sg_state_init(unsigned char *state);

/* Replay n samples from the state in state (updated to the state after the last
 * one), copying the whole state struct after every sample into states
 * (n x sg_state_size() bytes; NULL for none): the ISR's internal values, for
 * the bit-for-bit comparison with the integer model, a block at a time. */
void sg_replay_from(unsigned char *state, long n, const int16_t *isr_in, int16_t *isr_out, unsigned char *states);

/* The generated <prefix>_reset applied to the state in state (sg_state_size() bytes). */
void sg_state_reset(unsigned char *state);

/* Replay recorded ISR inputs (n x 2) open loop from servo_init; writes out.status of every call (n). */
void sg_replay_status(long n, const int16_t *isr_in, uint16_t *status);

/* The reference plant alone, from rest: y[k] = C x[k] + D u[k]; x[k+1] = A x[k] + B u[k]. */
int sg_plant_run(const sg_plant_t *p, long n, const double *u, double *y);

#endif /* SERVOGEN_CLOSED_LOOP_H */
