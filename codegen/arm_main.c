/* arm_main: a minimal Cortex-M4F image of one agent's firmware, for size and stack figures.
 *
 * Links agent 1's step (learning (16)(17), or experience (27) with -DFL_EXPERIENCE), the
 * boot-message function and the static buffers it needs, so arm-none-eabi-size of the
 * image reports flash (text + data) and RAM (data + bss) of a real deployment. Built
 * with -DFL_F32 it uses the single-precision firmware. The loop stands in for the timer
 * task; the volatile sink keeps the optimizer from dropping the work.
 */
#ifdef FL_F32
#include "formlearn_fw_f32.h"
#define FN(name) fl32_##name
#define FW(name) FL32_##name
#else
#include "formlearn_fw.h"
#define FN(name) fl_##name
#define FW(name) FL_##name
#endif

/* work arrays sized for exactly the two functions this image calls */
#ifdef FL_EXPERIENCE
#define STEP_SZ(k) FN(step_experience_1_SZ_##k)
#else
#define STEP_SZ(k) FN(step_learning_1_SZ_##k)
#endif
#define SZ(k) (STEP_SZ(k) > FN(message_SZ_##k) ? STEP_SZ(k) : FN(message_SZ_##k))
static casadi_real w[SZ(W)];
static casadi_int iw[SZ(IW) + 1];
static const casadi_real* arg[SZ(ARG)];
static casadi_real* res[SZ(RES)];

static casadi_real chi_hat[2][6], A_hat[2][36];
#ifndef FL_EXPERIENCE
static casadi_real W[2][FW(W_SIZE)];
#endif
static casadi_real slots[FW(MSG_SIZE) * FW(N_SLOTS)];
static casadi_real msg[FW(MSG_SIZE)];
static casadi_real eta[3], nu[3], tau[3], z1[3];
volatile casadi_real sink;

int main(void) {
  const casadi_real h = (casadi_real)0.01;
  const casadi_real weights[FW(N_SLOTS)] = FW(SLOT_WEIGHTS_1);
  int cur = 0, k;
  arg[0] = slots;
  arg[1] = weights;
  arg[2] = chi_hat[0];
  arg[3] = A_hat[0];
  res[0] = msg;
  FN(message)(arg, res, iw, w, 0);
  for (k = 0; k < 1000; ++k) {
    const int nxt = 1 - cur;
    int i = 0;
    arg[i++] = &h;
    arg[i++] = slots;
    arg[i++] = weights;
    arg[i++] = eta;
    arg[i++] = nu;
    arg[i++] = chi_hat[cur];
    arg[i++] = A_hat[cur];
    i = 0;
    res[i++] = tau;
    res[i++] = chi_hat[nxt];
    res[i++] = A_hat[nxt];
#ifdef FL_EXPERIENCE
    res[i++] = msg;
    res[i++] = z1;
    if (FN(step_experience_1)(arg, res, iw, w, 0)) return 1;
#else
    arg[7] = W[cur];
    res[i++] = W[nxt];
    res[i++] = msg;
    res[i++] = z1;
    if (FN(step_learning_1)(arg, res, iw, w, 0)) return 1;
#endif
    sink = tau[0];
    cur = nxt;
  }
  return 0;
}
