/* Bare-metal start of the PIL image on a Cortex-M with an FPU (linked by pil_link.ld).
 *
 * The vector table sits at address 0 (the reset value of VTOR): the initial stack
 * pointer, then the reset handler. Reset enables the FPU (CPACR: full access to CP10
 * and CP11) before any floating-point instruction runs, copies .data from its load
 * address, clears .bss and calls main; the exit status goes to the host through
 * semihosting. Every fault ends the program with status 1.
 */
#include "pil_io.h"

extern unsigned long _sidata[], _sdata[], _edata[], _sbss[], _ebss[], _estack[];
int main(void);
void pil_reset(void);
void pil_fault(void);

#define CPACR (*(volatile unsigned long*)0xE000ED88UL)

__attribute__((section(".vectors"), used))
const unsigned long pil_vectors[16] = {
    (unsigned long)_estack,   (unsigned long)pil_reset, (unsigned long)pil_fault,
    (unsigned long)pil_fault, (unsigned long)pil_fault, (unsigned long)pil_fault,
    (unsigned long)pil_fault, 0, 0, 0, 0, (unsigned long)pil_fault,
    (unsigned long)pil_fault, 0, (unsigned long)pil_fault, (unsigned long)pil_fault};

/* kept out of line: nothing here may use the FPU before pil_reset has enabled it */
__attribute__((noinline)) static void pil_run(void) {
  unsigned long *src = _sidata, *dst = _sdata;
  while (dst < _edata) *dst++ = *src++;
  for (dst = _sbss; dst < _ebss;) *dst++ = 0;
  pil_exit(main());
}

void pil_reset(void) {
  CPACR |= 0xFUL << 20;
  __asm__ volatile("dsb\n\tisb" ::: "memory");
  pil_run();
}

void pil_fault(void) { pil_exit(1); }
