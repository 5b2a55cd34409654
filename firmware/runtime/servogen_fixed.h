/*
 * servogen fixed-point runtime: the arithmetic contract, in C.
 *
 * Hand-written, not generated.  The generated <prefix>.c holds only data (the
 * coefficient tables and state layout) and the sequence of the ISR; every
 * arithmetic operation it performs is one of the primitives below.  The same
 * contract is implemented independently in Python
 * (codegen/fixedpoint/arith.py, used by the integer model), and the two are
 * compared bit for bit in the tests.
 *
 * Contract (README, "Arithmetic contract"):
 *  - Signals are int32_t, coefficients int32_t, accumulators int64_t.
 *    Integrator states are accumulators kept across samples (int64_t).
 *  - A product is (int64_t)c * (int64_t)x, optionally times 2^k (an exact
 *    alignment into the accumulator's format, applied to x where x * 2^k is
 *    proved to fit int32_t, else to the product); products are summed in order.
 *  - The generator proves, from worst-case (l1-norm) bounds, that no product,
 *    partial sum or stored value can exceed its type for any input sequence
 *    in range.  Nothing here wraps: there is no signed overflow (checked by
 *    UBSan in the tests).
 *  - A right shift rounds by the mode chosen at generation time.  Negative
 *    values are never shifted: the floor is taken on magnitudes, so every
 *    operation is defined behaviour in C99, whatever the compiler does with
 *    >> on negative operands.
 *  - Results that are not proved to fit are clamped (integrators, inputs)
 *    or saturated (DAC outputs) explicitly.
 *  - Only <stdint.h>; no float, no division, no libc, no assumption that
 *    int is 32 bits (every operation is done in int32_t/int64_t).
 */
#ifndef SERVOGEN_FIXED_H
#define SERVOGEN_FIXED_H

#include <stdint.h>

/* major * 10000 + minor * 100 + patch */
#define SG_RUNTIME_VERSION 10400L

/* acc + c * x, exact (|c|, |x| < 2^31, so |c * x| < 2^62). */
static inline int64_t sg_mac(int64_t acc, int32_t c, int32_t x)
{
    return acc + (int64_t)c * (int64_t)x;
}

/* acc + c * x * 2^k, k <= 62; the term is proved to fit int64. */
static inline int64_t sg_mac_shl(int64_t acc, int32_t c, int32_t x, unsigned k)
{
    return acc + (int64_t)c * (int64_t)x * ((int64_t)1 << k);
}

/* acc + c * x * 2^k as sg_mac_shl, with the alignment on the operand: the generator emits it only
 * where |x| * 2^k is proved to fit int32_t (and k <= 30), so x * 2^k is exact and the product is
 * the same integer (one 32-bit shift and a multiply-accumulate instead of a shifted 64-bit product). */
static inline int64_t sg_mac_scaled(int64_t acc, int32_t c, int32_t x, unsigned k)
{
    return acc + (int64_t)c * (int64_t)(x * ((int32_t)1 << k));
}

/* acc + v: a wide (int64) term added exactly. */
static inline int64_t sg_add(int64_t acc, int64_t v)
{
    return acc + v;
}

/* acc + v * 2^k. */
static inline int64_t sg_add_shl(int64_t acc, int64_t v, unsigned k)
{
    return acc + v * ((int64_t)1 << k);
}

/* The int64_t whose two's-complement bits are u.  C99 leaves (int64_t)u
 * implementation-defined above INT64_MAX; this spelling is defined for every u
 * (~u <= INT64_MAX there), and compilers emit no instruction for it. */
static inline int64_t sg_as_int64(uint64_t u)
{
    return u <= (uint64_t)INT64_MAX ? (int64_t)u : -(int64_t)(~u) - 1;
}

/* floor(x / 2^s) for 0 <= s <= 63 and every x, without shifting a negative value
 * and without a branch: x + 2^63 is in [0, 2^64) (unsigned arithmetic, exact),
 * and 2^63 is a multiple of 2^s, so floor((x + 2^63) / 2^s) = floor(x / 2^s) + 2^(63-s).
 * (The generator never emits a shift above 62.) */
static inline int64_t sg_floor_shift(int64_t x, unsigned s)
{
    const uint64_t bias = (uint64_t)1 << 63;
    return sg_as_int64((((uint64_t)x + bias) >> s) - (bias >> s));
}

/* Round half up: floor((acc + 2^(s-1)) / 2^s).  The addition is inside the proved bound. */
static inline int64_t sg_rshift_half_up(int64_t acc, unsigned s)
{
    if (s == 0u) {
        return acc;
    }
    return sg_floor_shift(acc + ((int64_t)1 << (s - 1u)), s);
}

/* Truncate toward minus infinity: floor(acc / 2^s). */
static inline int64_t sg_rshift_floor(int64_t acc, unsigned s)
{
    return sg_floor_shift(acc, s);
}

/* Round to nearest, ties to even (convergent rounding). */
static inline int64_t sg_rshift_half_even(int64_t acc, unsigned s)
{
    int64_t q;
    uint64_t r;
    uint64_t half;
    if (s == 0u) {
        return acc;
    }
    q = sg_floor_shift(acc, s);
    r = (uint64_t)acc & (((uint64_t)1 << s) - 1u);   /* acc - q * 2^s, in [0, 2^s): defined modulo 2^64 */
    half = (uint64_t)1 << (s - 1u);
    if (r > half || (r == half && (q % 2) != 0)) {
        q = q + 1;
    }
    return q;
}

/* Clamp to [lo, hi] (int64), the integrators' anti-windup and the DAC saturation. */
static inline int64_t sg_sat64(int64_t x, int64_t lo, int64_t hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

/* sg_sat64(x, -2^k, 2^k) for 1 <= k <= 62 (the integrators' anti-windup limits, a memory's clamp): the
 * same value, with the usual case first.  x is inside [-2^k, 2^k) when x + 2^k, as an unsigned 64-bit
 * word, is below 2^(k+1); for k >= 32 the high word alone decides (floor(x / 2^32), its bits plus
 * 2^(k-32) modulo 2^32, below 2^(k-31)).  Only the rest, 2^k itself among them, goes through the full
 * clamp.  (k is a constant at every call: the compiler keeps one of the two tests.) */
static inline int64_t sg_sat64_pow2(int64_t x, unsigned k)
{
    if (k >= 32u) {
        const uint32_t high = (uint32_t)((uint64_t)x >> 32);
        const uint32_t half = (uint32_t)1 << (k - 32u);
        if (high + half < half + half) {
            return x;
        }
    } else if ((uint64_t)x + ((uint64_t)1 << k) < ((uint64_t)2 << k)) {
        return x;
    }
    return sg_sat64(x, -((int64_t)1 << k), (int64_t)1 << k);
}

/* Clamp to [lo, hi] (int32), the ADC input range. */
static inline int32_t sg_clamp32(int32_t x, int32_t lo, int32_t hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

/* Ring buffers (the one-revolution memories, long FIR histories) are mirrored:
 * an array of 2 len values, each written at pos and pos + len, so the last len
 * values are the contiguous window starting at slot pos (that of x[n - len]), and
 * the generated code reads x[n - d] as window[len - d] with no index arithmetic.
 * pos is advanced after the writes. */
/* A counter that stops at limit (the samples before the memories learn). */
static inline int32_t sg_count_to(int32_t n, int32_t limit)
{
    return n < limit ? n + 1 : limit;
}

/* The write slot of the next sample (0 <= pos < len). */
static inline int32_t sg_ring_next(int32_t pos, int32_t len)
{
    return pos + 1 == len ? 0 : pos + 1;
}

#endif /* SERVOGEN_FIXED_H */
