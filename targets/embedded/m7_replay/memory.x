/* The mps2-an500 as QEMU models it: 4 MiB of ZBT SSRAM at 0 (code and the test vectors)
   and 16 MiB of RAM at 0x60000000 (data and the stack: the servo is large). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x60000000, LENGTH = 16M
}
