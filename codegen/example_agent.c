/* example_agent: the main loop of one AUV's firmware at a fixed rate (agent 1).
 *
 * Agent 1 hears only the virtual leader (slot table FL_SLOT_NODES_1). Every period h:
 *   1. read the neighbours' latest messages into the slots (here: the leader's),
 *   2. read eta, nu from the navigation system (here: the HIL plant fl_plant_1),
 *   3. call fl_step_learning_1 -> tau (to the thrusters), next internal state,
 *      the message to broadcast,
 *   4. swap the state buffers (outputs never alias inputs).
 * On a vehicle, steps 1-4 run in the timer task at rate 1/h and the plant below is the
 * water. The plant is the generated plant (1) of agent 1, integrated here with RK4 and
 * PLANT_SUBSTEPS substeps per period (hardware-in-the-loop style).
 *
 * All memory is static; the work arrays are sized by the generated *_SZ_* macros.
 * Exit status 0 if the run stayed finite and the final |z1_xy| < EXAMPLE_PASS_M (1 m); the
 * last line says PASS or FAIL and states that criterion.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fl_blocks.h"
#include "formlearn_fw.h"

#ifndef EXAMPLE_H
#define EXAMPLE_H 0.01 /* sample period [s] (100 Hz) */
#endif
#ifndef EXAMPLE_T_END
#define EXAMPLE_T_END 60.0
#endif
#ifndef EXAMPLE_PASS_M
#define EXAMPLE_PASS_M 1.0 /* pass: final |z1_xy| below this [m] */
#endif
#define PLANT_SUBSTEPS 10

/* one static work area serves every firmware function (largest sizes of the unit) */
static casadi_real fw_w[FL_MAX_SZ_W];
static casadi_int fw_iw[FL_MAX_SZ_IW + 1];
static const casadi_real* fw_arg[FL_MAX_SZ_ARG];
static casadi_real* fw_res[FL_MAX_SZ_RES];

static casadi_real plant_w[fl_plant_1_SZ_W + 1];
static casadi_int plant_iw[fl_plant_1_SZ_IW + 1];
static const casadi_real* plant_arg[fl_plant_1_SZ_ARG];
static casadi_real* plant_res[fl_plant_1_SZ_RES];

/* internal state, double-buffered */
static casadi_real chi_hat[2][6], A_hat[2][36], W[2][FL_W_SIZE];

static casadi_real slots[FL_MSG_SIZE * FL_N_SLOTS];
static casadi_real own_msg[FL_MSG_SIZE];

static void plant_rhs(const casadi_real* x, const casadi_real* tau, casadi_real* dx) {
  plant_arg[0] = x;
  plant_arg[1] = x + 3;
  plant_arg[2] = tau;
  plant_res[0] = dx;
  plant_res[1] = dx + 3;
  fl_plant_1(plant_arg, plant_res, plant_iw, plant_w, 0);
}

static void plant_rk4(casadi_real* x, const casadi_real* tau, casadi_real dt) {
  casadi_real k1[6], k2[6], k3[6], k4[6], y[6];
  int i;
  plant_rhs(x, tau, k1);
  for (i = 0; i < 6; ++i) y[i] = x[i] + dt / 2 * k1[i];
  plant_rhs(y, tau, k2);
  for (i = 0; i < 6; ++i) y[i] = x[i] + dt / 2 * k2[i];
  plant_rhs(y, tau, k3);
  for (i = 0; i < 6; ++i) y[i] = x[i] + dt * k3[i];
  plant_rhs(y, tau, k4);
  for (i = 0; i < 6; ++i) x[i] += dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
}

int main(void) {
  const casadi_real h = EXAMPLE_H;
  const int steps = (int)(EXAMPLE_T_END / EXAMPLE_H + 0.5);
  const int report_every = (int)(1.0 / EXAMPLE_H + 0.5);
  const int slot_nodes[FL_N_SLOTS] = FL_SLOT_NODES_1;
  const casadi_real slot_weights[FL_N_SLOTS] = FL_SLOT_WEIGHTS_1;
  const casadi_real eta0[3] = FL_ETA0_1, nu0[3] = FL_NU0_1;
  casadi_real chi0[6] = FL_CHI0, chi0_next[6], leader_msg[FL_MSG_SIZE];
  casadi_real x[6], tau[3], z1[3] = {0, 0, 0};
  int k, s, cur = 0;

  memcpy(x, eta0, sizeof eta0);
  memcpy(x + 3, nu0, sizeof nu0);
  memset(chi_hat, 0, sizeof chi_hat);
  memset(A_hat, 0, sizeof A_hat);
  memset(W, 0, sizeof W);

  /* boot: the leader's first message */
  fw_arg[0] = chi0;
  fw_res[0] = leader_msg;
  fl_leader_message(fw_arg, fw_res, fw_iw, fw_w, 0);

  printf("# t [s]   |z1_xy| [m]   tau = [X, Y, N]\n");
  for (k = 0; k < steps; ++k) {
    const int nxt = 1 - cur;
    /* 1. neighbours' messages into the slots (unused slots: zeros, weight 0) */
    memset(slots, 0, sizeof slots);
    for (s = 0; s < FL_N_SLOTS; ++s) {
      if (slot_nodes[s] == 0) memcpy(slots + s * FL_MSG_SIZE, leader_msg, sizeof leader_msg);
    }
    /* 2.-3. the firmware step; x = [eta, nu] is the measurement */
    fw_arg[0] = &h;
    fw_arg[1] = slots;
    fw_arg[2] = slot_weights;
    fw_arg[3] = x;
    fw_arg[4] = x + 3;
    fw_arg[5] = chi_hat[cur];
    fw_arg[6] = A_hat[cur];
    fw_arg[7] = W[cur];
    fw_res[0] = tau;
    fw_res[1] = chi_hat[nxt];
    fw_res[2] = A_hat[nxt];
    fw_res[3] = W[nxt];
    fw_res[4] = own_msg; /* broadcast this to the agents that hear agent 1 */
    fw_res[5] = z1;
    if (fl_step_learning_1(fw_arg, fw_res, fw_iw, fw_w, 0) != 0) return 1;
    cur = nxt; /* 4. */
    if (k % report_every == 0) {
      printf("%7.2f  %10.5f   [%9.3f, %9.3f, %9.3f]\n", k * h, sqrt(z1[0] * z1[0] + z1[1] * z1[1]),
             tau[0], tau[1], tau[2]);
    }
    /* the world moves on for one period: leader (virtual) and plant (HIL) */
    fw_arg[0] = &h;
    fw_arg[1] = chi0;
    fw_res[0] = chi0_next;
    fw_res[1] = leader_msg;
    fl_leader_step(fw_arg, fw_res, fw_iw, fw_w, 0);
    memcpy(chi0, chi0_next, sizeof chi0);
    for (s = 0; s < PLANT_SUBSTEPS; ++s) plant_rk4(x, tau, h / PLANT_SUBSTEPS);
    for (s = 0; s < 6; ++s) {
      if (!(fabs(x[s]) < 1e6)) {
        fprintf(stderr, "diverged at t = %.2f s\n", (k + 1) * h);
        printf("FAIL: pass criterion: the state stays finite (|x| < 1e6) and the final "
               "|z1_xy| < %g m\n", EXAMPLE_PASS_M);
        return 1;
      }
    }
  }
  {
    /* the pass criterion, printed with the verdict: the run stayed finite (checked every
     * period above) and agent 1 ends within EXAMPLE_PASS_M of its reference */
    const double e = sqrt(z1[0] * z1[0] + z1[1] * z1[1]);
    const int ok = e < EXAMPLE_PASS_M;
    printf("final |z1_xy| = %.5f m after %.1f s at h = %.3f s\n", e, steps * h, h);
    printf("%s: pass criterion: the state stays finite (|x| < 1e6) and the final |z1_xy| < "
           "%g m\n", ok ? "PASS" : "FAIL", EXAMPLE_PASS_M);
    return ok ? 0 : 1;
  }
}
