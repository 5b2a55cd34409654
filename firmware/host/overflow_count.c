/*
 * servogen host harness: counts the ISR's signed overflows and out-of-range shifts instead of
 * reporting them.  The sweep's harness compiles the generated ISR (and the runtime it inlines)
 * with -fsanitize=signed-integer-overflow,shift; gcc then calls these handlers (the recoverable
 * ones, gcc's default for these checks) at every overflowing operation.  Linked without libubsan,
 * they are ours: each adds one to a counter the sweep reads per variant.  The overflow proof says
 * the count is 0 for every input sequence; the sweep checks it on every plant it runs.
 * Host only (never built for the MCU).
 */
#include "overflow_count.h"

unsigned long sg_overflows;

/* A handler of two operands (add, sub, mul, divrem, shift): counts, and lets the ISR go on. */
#define SG_COUNT_BINARY(name)                              \
    void name(void *data, void *lhs, void *rhs);           \
    void name(void *data, void *lhs, void *rhs)            \
    {                                                      \
        (void)data; (void)lhs; (void)rhs;                  \
        ++sg_overflows;                                    \
    }

SG_COUNT_BINARY(__ubsan_handle_add_overflow)
SG_COUNT_BINARY(__ubsan_handle_sub_overflow)
SG_COUNT_BINARY(__ubsan_handle_mul_overflow)
SG_COUNT_BINARY(__ubsan_handle_divrem_overflow)
SG_COUNT_BINARY(__ubsan_handle_shift_out_of_bounds)

void __ubsan_handle_negate_overflow(void *data, void *value);
void __ubsan_handle_negate_overflow(void *data, void *value)
{
    (void)data; (void)value;
    ++sg_overflows;
}
