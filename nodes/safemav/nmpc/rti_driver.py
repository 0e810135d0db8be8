"""C source of the real-time-iteration driver (one Gauss-Newton SQP step with HPIPM).

The driver is compiled into the same shared library as the CasADi-generated stage functions
(``<name>_stage``, ``<name>_term``, ``<name>_plus``), so one ctypes call per control tick does:
linearise all stages, fill the HPIPM OCP QP (x0 eliminated: nx[0] = 0), optionally partially
condense it to N2 blocks, solve with the IPM and apply the step.  All memory is allocated once in
``rti_create``; ``rti_step`` allocates nothing.
"""

TEMPLATE = r"""
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>
#include "@NAME@.h"
#include <blasfeo_d_aux_ext_dep.h>
#include <hpipm_d_ocp_qp_ipm.h>
#include <hpipm_d_ocp_qp_dim.h>
#include <hpipm_d_ocp_qp.h>
#include <hpipm_d_ocp_qp_sol.h>
#include <hpipm_d_part_cond.h>

#define NX @NX@
#define NDX @NDX@
#define NU @NU@
#define NP @NP@

typedef struct {
  int N, N2, cond;
  /* casadi work */
  const casadi_real **arg; casadi_real **res; casadi_int *iw; casadi_real *w;
  /* per-stage buffers */
  double *A, *B, *b, *Q, *S, *R, *q, *r, *c;
  double *lb, *ub, *dx, *du;
  int *idxbu;
  /* hpipm */
  struct d_ocp_qp_dim dim, dim2;
  struct d_ocp_qp qp, qp2;
  struct d_ocp_qp_sol sol, sol2;
  struct d_ocp_qp_ipm_arg arg_ipm;
  struct d_ocp_qp_ipm_ws ws_ipm;
  struct d_part_cond_qp_arg arg_pc;
  struct d_part_cond_qp_ws ws_pc;
  int *block_size;
  int prepared; double cost_prep, t_prep;
  void *mem[12];
} rti_t;

static double now_ms(void) {
  struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

static void *xalloc(rti_t *h, int slot, size_t n) {
  void *p = calloc(1, n + 64); h->mem[slot] = p; return p;
}

static int work_init(rti_t *h) {
  casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0, a, r, i, w;
  @NAME@_stage_work(&a, &r, &i, &w);
  if (a > sz_arg) sz_arg = a; if (r > sz_res) sz_res = r; if (i > sz_iw) sz_iw = i; if (w > sz_w) sz_w = w;
  @NAME@_term_work(&a, &r, &i, &w);
  if (a > sz_arg) sz_arg = a; if (r > sz_res) sz_res = r; if (i > sz_iw) sz_iw = i; if (w > sz_w) sz_w = w;
  @NAME@_plus_work(&a, &r, &i, &w);
  if (a > sz_arg) sz_arg = a; if (r > sz_res) sz_res = r; if (i > sz_iw) sz_iw = i; if (w > sz_w) sz_w = w;
  h->arg = calloc(sz_arg + 1, sizeof(void *));
  h->res = calloc(sz_res + 1, sizeof(void *));
  h->iw = calloc(sz_iw + 1, sizeof(casadi_int));
  h->w = calloc(sz_w + 1, sizeof(casadi_real));
  return 0;
}

/* mode: 0 speed_abs, 1 speed, 2 balance, 3 robust */
void *rti_create(int N, int N2, int mode, int iter_max, double tol, double mu0, int ric_alg) {
  rti_t *h = calloc(1, sizeof(rti_t));
  int k;
  h->N = N; h->N2 = (N2 > 0 && N2 < N) ? N2 : N; h->cond = (h->N2 < N);
  work_init(h);
  h->A = calloc(NDX * NDX, sizeof(double)); h->B = calloc(NDX * NU, sizeof(double));
  h->b = calloc(NDX, sizeof(double)); h->Q = calloc(NDX * NDX, sizeof(double));
  h->S = calloc(NU * NDX, sizeof(double)); h->R = calloc(NU * NU, sizeof(double));
  h->q = calloc(NDX, sizeof(double)); h->r = calloc(NU, sizeof(double)); h->c = calloc(1, sizeof(double));
  h->lb = calloc(NU, sizeof(double)); h->ub = calloc(NU, sizeof(double));
  h->dx = calloc(NDX, sizeof(double)); h->du = calloc(NU, sizeof(double));
  h->idxbu = calloc(NU, sizeof(int));
  for (k = 0; k < NU; k++) h->idxbu[k] = k;

  int *nx = calloc(N + 1, sizeof(int)), *nu = calloc(N + 1, sizeof(int));
  int *nbx = calloc(N + 1, sizeof(int)), *nbu = calloc(N + 1, sizeof(int));
  int *ng = calloc(N + 1, sizeof(int)), *ns = calloc(N + 1, sizeof(int));
  for (k = 0; k <= N; k++) { nx[k] = (k == 0) ? 0 : NDX; nu[k] = (k < N) ? NU : 0; nbu[k] = nu[k]; }

  d_ocp_qp_dim_create(N, &h->dim, xalloc(h, 0, d_ocp_qp_dim_memsize(N)));
  for (k = 0; k <= N; k++) {
    d_ocp_qp_dim_set_nx(k, nx[k], &h->dim); d_ocp_qp_dim_set_nu(k, nu[k], &h->dim);
    d_ocp_qp_dim_set_nbx(k, 0, &h->dim); d_ocp_qp_dim_set_nbu(k, nbu[k], &h->dim);
    d_ocp_qp_dim_set_ng(k, 0, &h->dim); d_ocp_qp_dim_set_ns(k, 0, &h->dim);
  }
  d_ocp_qp_create(&h->dim, &h->qp, xalloc(h, 1, d_ocp_qp_memsize(&h->dim)));
  d_ocp_qp_sol_create(&h->dim, &h->sol, xalloc(h, 2, d_ocp_qp_sol_memsize(&h->dim)));
  for (k = 0; k < N; k++) d_ocp_qp_set_idxbu(k, h->idxbu, &h->qp);

  struct d_ocp_qp_dim *sdim = &h->dim;
  if (h->cond) {
    h->block_size = calloc(h->N2 + 1, sizeof(int));
    d_ocp_qp_dim_create(h->N2, &h->dim2, xalloc(h, 3, d_ocp_qp_dim_memsize(h->N2)));
    d_part_cond_qp_compute_block_size(N, h->N2, h->block_size);
    d_part_cond_qp_compute_dim(&h->dim, h->block_size, &h->dim2);
    d_part_cond_qp_arg_create(h->N2, &h->arg_pc, xalloc(h, 4, d_part_cond_qp_arg_memsize(h->N2)));
    d_part_cond_qp_arg_set_default(&h->arg_pc);
    d_part_cond_qp_arg_set_ric_alg(ric_alg, &h->arg_pc);
    d_part_cond_qp_ws_create(&h->dim, h->block_size, &h->dim2, &h->arg_pc, &h->ws_pc,
        xalloc(h, 5, d_part_cond_qp_ws_memsize(&h->dim, h->block_size, &h->dim2, &h->arg_pc)));
    d_ocp_qp_create(&h->dim2, &h->qp2, xalloc(h, 6, d_ocp_qp_memsize(&h->dim2)));
    d_ocp_qp_sol_create(&h->dim2, &h->sol2, xalloc(h, 7, d_ocp_qp_sol_memsize(&h->dim2)));
    sdim = &h->dim2;
  }
  d_ocp_qp_ipm_arg_create(sdim, &h->arg_ipm, xalloc(h, 8, d_ocp_qp_ipm_arg_memsize(sdim)));
  enum hpipm_mode m = (mode == 0) ? SPEED_ABS : (mode == 1) ? SPEED : (mode == 2) ? BALANCE : ROBUST;
  d_ocp_qp_ipm_arg_set_default(m, &h->arg_ipm);
  d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &h->arg_ipm);
  d_ocp_qp_ipm_arg_set_tol_stat(&tol, &h->arg_ipm);
  d_ocp_qp_ipm_arg_set_tol_eq(&tol, &h->arg_ipm);
  d_ocp_qp_ipm_arg_set_tol_ineq(&tol, &h->arg_ipm);
  d_ocp_qp_ipm_arg_set_tol_comp(&tol, &h->arg_ipm);
  d_ocp_qp_ipm_arg_set_mu0(&mu0, &h->arg_ipm);
  d_ocp_qp_ipm_arg_set_ric_alg(&ric_alg, &h->arg_ipm);
  d_ocp_qp_ipm_ws_create(sdim, &h->arg_ipm, &h->ws_ipm, xalloc(h, 9, d_ocp_qp_ipm_ws_memsize(sdim, &h->arg_ipm)));
  free(nx); free(nu); free(nbx); free(nbu); free(ng); free(ns);
  return h;
}

void rti_free(void *vh) {
  rti_t *h = vh; int k;
  if (!h) return;
  for (k = 0; k < 12; k++) free(h->mem[k]);
  free(h->arg); free(h->res); free(h->iw); free(h->w);
  free(h->A); free(h->B); free(h->b); free(h->Q); free(h->S); free(h->R); free(h->q); free(h->r); free(h->c);
  free(h->lb); free(h->ub); free(h->dx); free(h->du); free(h->idxbu); free(h->block_size);
  free(h);
}

static int lin_stage(rti_t *h, int k, double *X, double *U, const double *P,
                     const double *lbu, const double *ubu, double *cost) {
  int i;
  h->arg[0] = X + k * NX; h->arg[1] = U + k * NU; h->arg[2] = P + k * NP; h->arg[3] = X + (k + 1) * NX;
  h->res[0] = h->A; h->res[1] = h->B; h->res[2] = h->b; h->res[3] = h->Q; h->res[4] = h->S;
  h->res[5] = h->R; h->res[6] = h->q; h->res[7] = h->r; h->res[8] = h->c;
  if (@NAME@_stage(h->arg, h->res, h->iw, h->w, 0)) return -10;
  *cost += h->c[0];
  if (k > 0) {
    d_ocp_qp_set_A(k, h->A, &h->qp);
    d_ocp_qp_set_Q(k, h->Q, &h->qp);
    d_ocp_qp_set_S(k, h->S, &h->qp);
    d_ocp_qp_set_q(k, h->q, &h->qp);
  }
  d_ocp_qp_set_B(k, h->B, &h->qp);
  d_ocp_qp_set_b(k, h->b, &h->qp);
  d_ocp_qp_set_R(k, h->R, &h->qp);
  d_ocp_qp_set_r(k, h->r, &h->qp);
  for (i = 0; i < NU; i++) { h->lb[i] = lbu[k * NU + i] - U[k * NU + i]; h->ub[i] = ubu[k * NU + i] - U[k * NU + i]; }
  d_ocp_qp_set_lbu(k, h->lb, &h->qp);
  d_ocp_qp_set_ubu(k, h->ub, &h->qp);
  return 0;
}

/* Preparation phase (before the measurement): linearise stages 1..N-1 and the terminal cost
   around the current guess X, U.  Returns 0 or a negative error. */
int rti_prepare(void *vh, double *X, double *U, const double *P, const double *lbu, const double *ubu) {
  rti_t *h = vh; int N = h->N, k;
  double t0 = now_ms(), cost = 0.0;
  for (k = 1; k < N; k++) { int e = lin_stage(h, k, X, U, P, lbu, ubu, &cost); if (e) return e; }
  h->arg[0] = X + N * NX; h->arg[1] = P + N * NP;
  h->res[0] = h->Q; h->res[1] = h->q; h->res[2] = h->c;
  if (@NAME@_term(h->arg, h->res, h->iw, h->w, 0)) return -11;
  cost += h->c[0];
  d_ocp_qp_set_Q(N, h->Q, &h->qp);
  d_ocp_qp_set_q(N, h->q, &h->qp);
  h->cost_prep = cost; h->t_prep = now_ms() - t0; h->prepared = 1;
  return 0;
}

/* Feedback phase: x0 into X[0], linearise stage 0, solve the QP, apply the step.
   X (N+1)xNX, U NxNU, P (N+1)xNP, lbu/ubu NxNU, all row-major (C order); must be the arrays
   given to rti_prepare.  info: [status, iterations, cost_at_linearisation, t_lin_ms, t_qp_ms,
   max_res_stat, max_res_eq, max_res_ineq, max_res_comp, max_abs_step]  */
int rti_feedback(void *vh, const double *x0, double *X, double *U, const double *P,
                 const double *lbu, const double *ubu, double *info) {
  rti_t *h = vh; int N = h->N, k, i;
  if (!h->prepared) return -13;
  h->prepared = 0;
  double t0 = now_ms(), cost = h->cost_prep;
  memcpy(X, x0, NX * sizeof(double));
  { int e = lin_stage(h, 0, X, U, P, lbu, ubu, &cost); if (e) return e; }
  double t1 = now_ms();
  int status, iter;
  if (h->cond) {
    d_part_cond_qp_cond(&h->qp, &h->qp2, &h->arg_pc, &h->ws_pc);
    d_ocp_qp_ipm_solve(&h->qp2, &h->sol2, &h->arg_ipm, &h->ws_ipm);
#if __has_include(<hpipm_d_ocp_qp_seed.h>)
    d_part_cond_qp_expand_sol(&h->qp, &h->sol2, &h->sol, &h->arg_pc, &h->ws_pc);
#else  /* older HPIPM (e.g. the one shipped with acados builds) */
    d_part_cond_qp_expand_sol(&h->qp, &h->qp2, &h->sol2, &h->sol, &h->arg_pc, &h->ws_pc);
#endif
  } else {
    d_ocp_qp_ipm_solve(&h->qp, &h->sol, &h->arg_ipm, &h->ws_ipm);
  }
  d_ocp_qp_ipm_get_status(&h->ws_ipm, &status);
  d_ocp_qp_ipm_get_iter(&h->ws_ipm, &iter);
  double rs, re, ri, rc;
  d_ocp_qp_ipm_get_max_res_stat(&h->ws_ipm, &rs);
  d_ocp_qp_ipm_get_max_res_eq(&h->ws_ipm, &re);
  d_ocp_qp_ipm_get_max_res_ineq(&h->ws_ipm, &ri);
  d_ocp_qp_ipm_get_max_res_comp(&h->ws_ipm, &rc);
  double maxstep = 0.0;
  int ok = (status == 0 || status == 1);
  if (ok) {
    /* check the step is finite before applying it */
    for (k = 0; k < N && ok; k++) {
      d_ocp_qp_sol_get_u(k, &h->sol, h->du);
      for (i = 0; i < NU; i++) { if (!isfinite(h->du[i])) ok = 0; if (fabs(h->du[i]) > maxstep) maxstep = fabs(h->du[i]); }
    }
    for (k = 1; k <= N && ok; k++) {
      d_ocp_qp_sol_get_x(k, &h->sol, h->dx);
      for (i = 0; i < NDX; i++) { if (!isfinite(h->dx[i])) ok = 0; if (fabs(h->dx[i]) > maxstep) maxstep = fabs(h->dx[i]); }
    }
  }
  if (ok) {
    for (k = 0; k < N; k++) {
      d_ocp_qp_sol_get_u(k, &h->sol, h->du);
      for (i = 0; i < NU; i++) U[k * NU + i] += h->du[i];
    }
    double xt[NX];
    for (k = 1; k <= N; k++) {
      d_ocp_qp_sol_get_x(k, &h->sol, h->dx);
      h->arg[0] = X + k * NX; h->arg[1] = h->dx; h->res[0] = xt;
      if (@NAME@_plus(h->arg, h->res, h->iw, h->w, 0)) return -12;
      memcpy(X + k * NX, xt, NX * sizeof(double));
    }
  }
  double t2 = now_ms();
  info[0] = ok ? status : (status == 0 || status == 1 ? 3 : status);
  info[1] = iter; info[2] = cost; info[3] = (t1 - t0) + h->t_prep; info[4] = t2 - t1;
  info[5] = rs; info[6] = re; info[7] = ri; info[8] = rc; info[9] = maxstep;
  return ok ? 0 : 1;
}

/* One full RTI step = preparation + feedback. */
int rti_step(void *vh, const double *x0, double *X, double *U, const double *P,
             const double *lbu, const double *ubu, double *info) {
  int e = rti_prepare(vh, X, U, P, lbu, ubu);
  if (e) return e;
  return rti_feedback(vh, x0, X, U, P, lbu, ubu, info);
}

/* Linearisation only (for tests): stage k data into out buffers (column-major as HPIPM). */
int rti_eval_stage(void *vh, const double *x, const double *u, const double *p, const double *xn,
                   double *A, double *B, double *b, double *Q, double *S, double *R, double *q, double *r, double *c) {
  rti_t *h = vh;
  h->arg[0] = x; h->arg[1] = u; h->arg[2] = p; h->arg[3] = xn;
  h->res[0] = A; h->res[1] = B; h->res[2] = b; h->res[3] = Q; h->res[4] = S;
  h->res[5] = R; h->res[6] = q; h->res[7] = r; h->res[8] = c;
  return @NAME@_stage(h->arg, h->res, h->iw, h->w, 0);
}
"""


def render(name: str, nx: int, ndx: int, nu: int, np_: int) -> str:
    return (TEMPLATE.replace("@NAME@", name).replace("@NX@", str(nx)).replace("@NDX@", str(ndx))
            .replace("@NU@", str(nu)).replace("@NP@", str(np_)))
