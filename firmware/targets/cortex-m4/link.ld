/*
 * servogen test image for a Cortex-M4 (the memory map of an STM32F405/407:
 * 1 MiB of flash at 0x08000000, 128 KiB of contiguous SRAM at 0x20000000).
 * Hand-written; used by `make cross` and `servogen pil`.
 *
 * Flash holds the vector table, code, constants (the coefficient tables) and
 * the initial values of .data; RAM holds .data, .bss (the servo state) and
 * the stack.  The link fails if the stack reserve does not fit.
 */
ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}

_stack_reserve = 0x1000;            /* 4 KiB; servo_step's own frame is far below it */
_estack = ORIGIN(RAM) + LENGTH(RAM);

SECTIONS
{
    .isr_vector : ALIGN(4)
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text : ALIGN(4)
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

    _sidata = LOADADDR(.data);
    .data : ALIGN(4)
    {
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) : ALIGN(4)
    {
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    ASSERT(_ebss + _stack_reserve <= _estack, "servogen: the servo state and the stack do not fit in RAM")

    /DISCARD/ : { *(.comment) *(.ARM.attributes) }
}
