/* pil_io on an emulated Cortex-M: ARM semihosting (bkpt 0xab) and SysTick.
 *
 * Semihosting operations (ARM's semihosting specification): SYS_OPEN 0x01,
 * SYS_CLOSE 0x02, SYS_WRITE 0x05, SYS_READ 0x06, SYS_EXIT_EXTENDED 0x20 (QEMU exits
 * with the status). SysTick counts down
 * from 2^24 - 1 on the processor clock; under QEMU's -icount shift=0 the virtual time
 * advances 1 ns per instruction, so a tick is (1e9 / clock rate) instructions.
 */
#include <string.h>

#include "pil_io.h"

#define SYS_OPEN 0x01
#define SYS_CLOSE 0x02
#define SYS_WRITE 0x05
#define SYS_READ 0x06
#define SYS_EXIT_EXTENDED 0x20
#define ADP_STOPPED_APPLICATION_EXIT 0x20026

#define SYST_CSR (*(volatile unsigned long*)0xE000E010UL)
#define SYST_RVR (*(volatile unsigned long*)0xE000E014UL)
#define SYST_CVR (*(volatile unsigned long*)0xE000E018UL)

static long semihost(long op, void* arg) {
  register long r0 __asm__("r0") = op;
  register void* r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

int pil_open(const char* name, int for_writing) {
  /* mode 1 = "rb", 5 = "wb" */
  long block[3];
  block[0] = (long)name;
  block[1] = for_writing ? 5 : 1;
  block[2] = (long)strlen(name);
  return (int)semihost(SYS_OPEN, block);
}

int pil_read(int fd, void* buf, unsigned long n) {
  long block[3];
  block[0] = fd;
  block[1] = (long)buf;
  block[2] = (long)n;
  return semihost(SYS_READ, block) == 0 ? 0 : 1; /* returns the bytes not read */
}

int pil_write(int fd, const void* buf, unsigned long n) {
  long block[3];
  block[0] = fd;
  block[1] = (long)buf;
  block[2] = (long)n;
  return semihost(SYS_WRITE, block) == 0 ? 0 : 1;
}

void pil_close(int fd) {
  long block[1];
  block[0] = fd;
  semihost(SYS_CLOSE, block);
}

void pil_clock_init(void) {
  SYST_RVR = 0xFFFFFFUL;
  SYST_CVR = 0;
  SYST_CSR = 5; /* enable, processor clock, no interrupt */
}

unsigned long pil_clock(void) { return SYST_CVR; }

#define CALIBRATION_LOOPS 1000000UL

unsigned long pil_calibrate(unsigned long* instructions) {
  unsigned long n = CALIBRATION_LOOPS, t0, t1;
  t0 = SYST_CVR;
  /* two instructions per pass (subs, bne) */
  __asm__ volatile("1:\n\tsubs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
  t1 = SYST_CVR;
  *instructions = 2 * CALIBRATION_LOOPS;
  return (t0 - t1) & 0xFFFFFFUL;
}

void pil_exit(int status) {
  long block[2];
  block[0] = ADP_STOPPED_APPLICATION_EXIT;
  block[1] = status;
  semihost(SYS_EXIT_EXTENDED, block);
  for (;;) {
  }
}
