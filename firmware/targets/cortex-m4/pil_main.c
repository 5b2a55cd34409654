/*
 * The servogen processor-in-the-loop image (hand-written).
 *
 * One instance of the generated servo's state, input and output lives in .bss
 * at a symbol the emulator finds (sg_pil_state, sg_pil_in, sg_pil_out).  main()
 * initialises the servo and waits in sg_pil_idle(); `servogen pil` then calls
 * <prefix>_step itself, once per recorded sample, with r0-r2 pointing at these
 * objects (the AAPCS call a timer interrupt handler would make), and returns
 * into sg_pil_halt().  On a board, the same calls would sit in the sample
 * timer's interrupt handler, between the ADC read and the DAC write.
 *
 * Build: see codegen/target/cross.py (SG_PREFIX and SG_HEADER name the servo).
 */
#include SG_HEADER

#define SG_CAT2(a, b) a##b
#define SG_CAT(a, b) SG_CAT2(a, b)
#define SG_FN(name) SG_CAT(SG_PREFIX, name)
#define SG_TYPE(name) SG_CAT(SG_PREFIX, name)

SG_TYPE(_state_t) sg_pil_state;
SG_TYPE(_in_t) sg_pil_in;
SG_TYPE(_out_t) sg_pil_out;

/* The emulator stops when execution reaches these addresses. */
__attribute__((noinline, used)) void sg_pil_idle(void)
{
    __asm__ volatile ("nop");
}

__attribute__((noinline, used)) void sg_pil_halt(void)
{
    __asm__ volatile ("bkpt #0");
}

int main(void)
{
    SG_FN(_init)(&sg_pil_state);
    for (;;) {
        sg_pil_idle();
    }
}
