/* MPS3 AN547 (Cortex-M55, SSE-300) as QEMU 7.2 models it (`info mtree`), at the Secure
 * aliases (the core boots Secure and may not fetch code from Non-secure addresses):
 *   0x10000000 512 KiB ITCM        code (vector table at its start: the core's reset VTOR)
 *   0x30000000 512 KiB DTCM        data, bss, stack
 *   0x38000000   8 MiB QSPI flash  the embedded model
 *   0x70000000 256 MiB DDR4 (Secure window of the 2 GiB at 0x60000000): a blob placed by
 *                                  QEMU's loader; the paper-size blob (~34 MB) fits here only. */
MEMORY
{
  FLASH : ORIGIN = 0x10000000, LENGTH = 512K
  RAM   : ORIGIN = 0x30000000, LENGTH = 512K
  QSPI  : ORIGIN = 0x38000000, LENGTH = 8M
}
REGION_ALIAS("MODEL", QSPI);

SECTIONS
{
  .model : ALIGN(64)
  {
    KEEP(*(.model .model.*));
  } > MODEL
} INSERT AFTER .rodata;
