/* STM32H743ZI (NUCLEO-H743ZI2) memory map, RM0433 section 2.3.
 *
 * DTCM (128K at 0x2000_0000, zero wait states, never cached) holds the stack and the small
 * statics (.data/.bss: CAN queues, executor, the defmt RTT buffer, which the debugger reads
 * through the AHBS port, coherent even with the D-cache on). The stack takes the LOWER 96K
 * and grows down towards 0x2000_0000, so an overflow runs off the bottom of DTCM into
 * unmapped space and faults at once instead of silently overwriting .bss (the flip-link
 * layout, done in the linker script). 96K: building the node (Node::new) needs ~69 KB of
 * stack once at start-up; a tick needs far less.
 *
 * The two 256 KiB weight banks do not fit together in any one SRAM (a bank is 256 KiB of
 * bytes plus its plan), so bank A goes to AXI SRAM and bank B to SRAM1-3; the ~60 KB node
 * (its ~26 KB inference workspace included) sits after bank A in AXI SRAM. All read through
 * the D-cache. These sections are NOLOAD: main() initialises them in place.
 */
MEMORY
{
  /* Bank 1 only: bank 2 (0x0810_0000, 1 MiB) holds the policy slots (src/slot_flash.rs), so
   * the linker fails an image that would grow into them. */
  FLASH   : ORIGIN = 0x08000000, LENGTH = 1024K
  /* DTCM 128K = STACK 96K + RAM 32K */
  STACK   : ORIGIN = 0x20000000, LENGTH = 96K
  RAM     : ORIGIN = 0x20018000, LENGTH = 32K
  /* AXI SRAM (D1) */
  AXISRAM : ORIGIN = 0x24000000, LENGTH = 512K
  /* SRAM1 128K + SRAM2 128K + SRAM3 32K (D2), contiguous */
  SRAM123 : ORIGIN = 0x30000000, LENGTH = 288K
  /* SRAM4 (D3) */
  SRAM4   : ORIGIN = 0x38000000, LENGTH = 64K
}

/* Full-descending stack from the top of STACK; cortex-m-rt checks start >= end. */
_stack_start = ORIGIN(STACK) + LENGTH(STACK);
_stack_end = ORIGIN(STACK);

SECTIONS
{
  .axisram (NOLOAD) : ALIGN(8)
  {
    *(.axisram .axisram.*);
    . = ALIGN(8);
  } > AXISRAM

  .sram123 (NOLOAD) : ALIGN(8)
  {
    *(.sram123 .sram123.*);
    . = ALIGN(8);
  } > SRAM123

  .sram4 (NOLOAD) : ALIGN(8)
  {
    *(.sram4 .sram4.*);
    . = ALIGN(8);
  } > SRAM4
} INSERT AFTER .uninit;
/* After .uninit, not .bss: cortex-m-rt sets __ebss right after the .bss statement, so
 * sections inserted after .bss would be zeroed at reset as if they were .bss (0x2001_8000
 * up to the end of SRAM4, across unmapped space). These are initialised by main(). */
