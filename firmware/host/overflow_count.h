/* servogen host harness: the ISR's signed overflows, counted (see overflow_count.c).  Host only. */
#ifndef SERVOGEN_OVERFLOW_COUNT_H
#define SERVOGEN_OVERFLOW_COUNT_H

/* Overflowing operations since the last sg_overflow_reset (always 0 in a harness built without the check). */
extern unsigned long sg_overflows;

unsigned long sg_overflow_count(void);
void sg_overflow_reset(void);

#endif /* SERVOGEN_OVERFLOW_COUNT_H */
