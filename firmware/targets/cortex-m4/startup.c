/*
 * Minimal Cortex-M4 startup for the servogen test image (hand-written).
 *
 * The vector table holds the initial stack pointer and the handlers; the reset
 * handler copies .data from flash, zeroes .bss and calls main().  Nothing else
 * of a C library is assumed: the image links with -nostdlib and libgcc only.
 */
#include <stdint.h>

extern uint32_t _estack;
extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss;

int main(void);
void Reset_Handler(void);
void Default_Handler(void);

/* The 16 system exception entries of the ARMv7-M vector table (ARM DDI 0403, B1.5.3). */
typedef struct {
    uint32_t *initial_sp;
    void (*handler[15])(void);
} vector_table_t;

__attribute__((section(".isr_vector"), used))
const vector_table_t sg_vectors = {
    &_estack,
    {
        Reset_Handler,      /* 1  reset */
        Default_Handler,    /* 2  NMI */
        Default_Handler,    /* 3  HardFault */
        Default_Handler,    /* 4  MemManage */
        Default_Handler,    /* 5  BusFault */
        Default_Handler,    /* 6  UsageFault */
        0, 0, 0, 0,         /* 7-10 reserved */
        Default_Handler,    /* 11 SVCall */
        Default_Handler,    /* 12 DebugMonitor */
        0,                  /* 13 reserved */
        Default_Handler,    /* 14 PendSV */
        Default_Handler     /* 15 SysTick */
    }
};

void Reset_Handler(void)
{
    const uint32_t *src = &_sidata;
    uint32_t *dst;
    for (dst = &_sdata; dst < &_edata; ++dst) {
        *dst = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
    (void)main();
    for (;;) {
    }
}

void Default_Handler(void)
{
    for (;;) {
    }
}
