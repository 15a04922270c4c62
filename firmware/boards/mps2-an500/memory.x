/* MPS2 AN500 (Cortex-M7) as QEMU 7.2 models it (`info mtree`):
 *   0x00000000  4 MiB  ZBT SSRAM1   code and the embedded model: plays the part of flash
 *   0x20000000  4 MiB  ZBT SSRAM2/3 data, bss, stack
 *   0x60000000 16 MiB  "mps.ram"    a blob placed by QEMU's loader (firmware/src/board.rs)
 * The paper-size blob (~34 MB f16) fits none of them. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
REGION_ALIAS("MODEL", FLASH);

SECTIONS
{
  .model : ALIGN(64)
  {
    KEEP(*(.model .model.*));
  } > MODEL
} INSERT AFTER .rodata;
