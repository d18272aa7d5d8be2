/* pil_io: what the processor-in-the-loop harness needs from its platform.
 *
 * Two implementations: pil_io_semihost.c on the emulated Cortex-M (ARM semihosting
 * for the files and the exit, SysTick for the time of a step) and pil_io_host.c on
 * the host (stdio, no clock). The harness itself is the same C on both.
 */
#ifndef FL_PIL_IO_H
#define FL_PIL_IO_H

/* Open a file of the working directory; -1 on failure. */
int pil_open(const char* name, int for_writing);
/* Read or write exactly n bytes; 0 on success. */
int pil_read(int fd, void* buf, unsigned long n);
int pil_write(int fd, const void* buf, unsigned long n);
void pil_close(int fd);
/* Start the step clock (SysTick on the target); a no-op on the host. */
void pil_clock_init(void);
/* The free-running down counter (24 bits) of the step clock; 0 on the host. */
unsigned long pil_clock(void);
/* Ticks of the step clock over a loop of *instructions instructions (the clock's
 * instructions per tick under QEMU's -icount); 0 on the host. */
unsigned long pil_calibrate(unsigned long* instructions);
/* End the program with this status (0 success). */
void pil_exit(int status);

#endif /* FL_PIL_IO_H */
