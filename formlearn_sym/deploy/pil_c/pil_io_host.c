/* pil_io on the host: stdio files; the host has no step clock (pil_clock is 0). */
#include <stdio.h>
#include <stdlib.h>

#include "pil_io.h"

#define MAX_FILES 4
static FILE* files[MAX_FILES];

int pil_open(const char* name, int for_writing) {
  int k;
  for (k = 0; k < MAX_FILES; ++k) {
    if (!files[k]) {
      files[k] = fopen(name, for_writing ? "wb" : "rb");
      return files[k] ? k : -1;
    }
  }
  return -1;
}

int pil_read(int fd, void* buf, unsigned long n) {
  return fread(buf, 1, n, files[fd]) == n ? 0 : 1;
}

int pil_write(int fd, const void* buf, unsigned long n) {
  return fwrite(buf, 1, n, files[fd]) == n ? 0 : 1;
}

void pil_close(int fd) {
  if (files[fd]) fclose(files[fd]);
  files[fd] = NULL;
}

void pil_clock_init(void) {}

unsigned long pil_clock(void) { return 0; }

unsigned long pil_calibrate(unsigned long* instructions) {
  *instructions = 0;
  return 0;
}

void pil_exit(int status) { exit(status); }
