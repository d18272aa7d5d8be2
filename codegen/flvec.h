/* flvec.h: reader of the binary test-vector files of formlearn_sym.export.verify.
 *
 * Layout (native byte order; written and read on the same host):
 *   "FLVEC02\n" (8 bytes), int32 n_functions, then per function:
 *     char name[64] (NUL padded), int32 n_points, int32 n_in, int32 n_out,
 *     int32 nnz[n_in + n_out],
 *     float64 values[n_points][sum nnz]  (inputs then CasADi's outputs, column-major)
 * No allocation: the caller provides the buffers.
 */
#ifndef FLVEC_H
#define FLVEC_H

#include <stdio.h>
#include <string.h>

#define FLVEC_MAX_IO 32
#define FLVEC_NAME 64

typedef struct {
  char name[FLVEC_NAME];
  int n_points, n_in, n_out;
  int nnz_in[FLVEC_MAX_IO], nnz_out[FLVEC_MAX_IO];
  long tot_in, tot_out;
} flvec_header;

/* Open a file and read its function count; NULL on error. */
static inline FILE* flvec_open(const char* path, int* n_functions) {
  char magic[8];
  int n;
  FILE* fp = fopen(path, "rb");
  if (!fp) return NULL;
  if (fread(magic, 1, 8, fp) != 8 || memcmp(magic, "FLVEC02\n", 8) != 0 ||
      fread(&n, sizeof n, 1, fp) != 1) {
    fclose(fp);
    return NULL;
  }
  *n_functions = n;
  return fp;
}

/* Read the next function header; 0 on success. */
static inline int flvec_header_read(FILE* fp, flvec_header* h) {
  int k, v;
  if (fread(h->name, 1, FLVEC_NAME, fp) != FLVEC_NAME) return 1;
  h->name[FLVEC_NAME - 1] = '\0';
  if (fread(&h->n_points, sizeof(int), 1, fp) != 1 || fread(&h->n_in, sizeof(int), 1, fp) != 1 ||
      fread(&h->n_out, sizeof(int), 1, fp) != 1)
    return 1;
  if (h->n_in < 0 || h->n_out < 0 || h->n_in > FLVEC_MAX_IO || h->n_out > FLVEC_MAX_IO) return 1;
  h->tot_in = h->tot_out = 0;
  for (k = 0; k < h->n_in + h->n_out; ++k) {
    if (fread(&v, sizeof v, 1, fp) != 1 || v < 0) return 1;
    if (k < h->n_in) {
      h->nnz_in[k] = v;
      h->tot_in += v;
    } else {
      h->nnz_out[k - h->n_in] = v;
      h->tot_out += v;
    }
  }
  return 0;
}

/* Skip the remaining `points` points of the current function; 0 on success. */
static inline int flvec_skip(FILE* fp, const flvec_header* h, int points) {
  return fseek(fp, (long)points * (h->tot_in + h->tot_out) * (long)sizeof(double), SEEK_CUR);
}

/* Read one point: inputs into in[tot_in], expected outputs into out[tot_out]. */
static inline int flvec_point(FILE* fp, const flvec_header* h, double* in, double* out) {
  if (fread(in, sizeof(double), (size_t)h->tot_in, fp) != (size_t)h->tot_in) return 1;
  if (fread(out, sizeof(double), (size_t)h->tot_out, fp) != (size_t)h->tot_out) return 1;
  return 0;
}

#endif /* FLVEC_H */
