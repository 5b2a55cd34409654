/* servogen host harness: the ISR's signed overflows, counted (see overflow_count.c).  Host only. */
#ifndef SERVOGEN_OVERFLOW_COUNT_H
#define SERVOGEN_OVERFLOW_COUNT_H

/* Overflowing operations so far in this process (always 0 in a harness built without the check);
 * sg_closed_loop_batch attributes them to its plants by the difference over each call. */
extern unsigned long sg_overflows;

#endif /* SERVOGEN_OVERFLOW_COUNT_H */
