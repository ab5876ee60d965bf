/* QEMU mps2-an386 (Cortex-M4F, AN386) and mps2-an500 (Cortex-M7, AN500) share
 * this part of the memory map: ZBT SSRAM1 (4 MiB) at 0x00000000 holds the code and
 * read-only data ("flash"), ZBT SSRAM2/3 (4 MiB) at 0x20000000 the RAM. The lengths
 * here are the project's budgets, not the boards' sizes: the link fails if the
 * tiny q8 firmware outgrows 1 MiB of flash or 768 KiB of RAM (the engine arena,
 * a streaming ring of two encoded keyframes, the depth map and the stack). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 768K
}
