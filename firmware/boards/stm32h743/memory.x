/* STM32H743ZI (NUCLEO-H743ZI2) memory map, RM0433 section 2.3.
 *
 * RAM is the DTCM: zero wait states at the core clock and never cached, so the stack, the
 * node (its inference workspace is the hottest data of a tick) and the defmt RTT buffer live
 * there; the debugger reads RTT through the AHBS port, coherent even with the D-cache on.
 * The two 256 KiB weight banks do not fit together in any one SRAM (a bank is 256 KiB of
 * bytes plus its plan), so bank A goes to AXI SRAM and bank B to SRAM1-3; both are read
 * through the D-cache. Those sections are NOLOAD: main() initialises them in place.
 */
MEMORY
{
  /* Two 1 MiB banks, contiguous. */
  FLASH   : ORIGIN = 0x08000000, LENGTH = 2048K
  /* DTCM */
  RAM     : ORIGIN = 0x20000000, LENGTH = 128K
  /* AXI SRAM (D1) */
  AXISRAM : ORIGIN = 0x24000000, LENGTH = 512K
  /* SRAM1 128K + SRAM2 128K + SRAM3 32K (D2), contiguous */
  SRAM123 : ORIGIN = 0x30000000, LENGTH = 288K
  /* SRAM4 (D3) */
  SRAM4   : ORIGIN = 0x38000000, LENGTH = 64K
}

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
} INSERT AFTER .bss;
