/* satmpc-bench's quick feasibility test in C: sqpmethod's loop around condensed QPs
 * (see quick_sqp.py). What it needs before it (CasADi's generated code, the problem's
 * macros and arrays), what it provides and its return codes: quick_sqp.h. */
#include "quick_sqp.h"
#include <math.h>
#include <stddef.h>
#include <string.h>

enum satmpc_quick_code {
  QUICK_OK = QS_OK,                          /* the SQP stopped (converged or at a limit) */
  QUICK_EVAL_FAILED = QS_EVAL_FAILED,        /* a generated function failed: z is the last iterate */
  QUICK_GUESS_NOT_FINITE = QS_GUESS_NOT_FINITE,   /* test: the rollout of u = 0 left the finite numbers */
  QUICK_INPUTS_NOT_FINITE = QS_INPUTS_NOT_FINITE  /* test: the SQP's inputs are not finite */
};

/* The workspace, as one table: each field and its number of doubles, in the order they
 * are carved from the caller's work vector after CasADi's own (SZ_W); the struct
 * quick_ws, QUICK_WS_DOUBLES and quick_carve are all made from it. */
#define QUICK_WS_FIELDS(X) \
  X(z, NW + NG)     /* the iterate: w, then g(w) */ \
  X(lam, NW + NG) \
  X(gf, NW) \
  X(J, NG * NW) \
  X(B, NW * NW) \
  X(gLag, NW) \
  X(dx, NW) \
  X(dlam, NW + NG) \
  X(lbdz, NW + NG) \
  X(ubdz, NW + NG) \
  X(zc, NW + NG) \
  X(T, NW * NU)     /* the condensing: dx = T du + t0 */ \
  X(t0, NW) \
  X(Hc, NU * NU) \
  X(gc, NU) \
  X(Ac, NA * NU) \
  X(lba, NA) \
  X(uba, NA) \
  X(lbu, NU) \
  X(ubu, NU) \
  X(du, NU) \
  X(lam_a, NA) \
  X(lam_u, NU) \
  X(BT, NW * NU) \
  X(tmp, NW) \
  X(wz, NW)         /* the test's guess and SQP answer */ \
  X(u0, QT_N * QT_NM)

#define QUICK_FIELD(name, count) double *name;
typedef struct {
  double *casadi_w; /* CasADi's work vector (SZ_W) */
  casadi_int *iw;   /* CasADi's integer work (SZ_IW) */
  QUICK_WS_FIELDS(QUICK_FIELD)
} quick_ws;
#undef QUICK_FIELD

#define QUICK_COUNT(name, count) +(count)
#define QUICK_WS_DOUBLES ((size_t)(SZ_W + 1) + (size_t)(0 QUICK_WS_FIELDS(QUICK_COUNT)))

static void quick_carve(quick_ws *s, double *w, casadi_int *iw) {
  s->casadi_w = w;
  s->iw = iw;
  w += SZ_W + 1;
#define TAKE(field, count) s->field = w, w += (count);
  QUICK_WS_FIELDS(TAKE)
#undef TAKE
}

CASADI_SYMBOL_EXPORT size_t satmpc_quick_work_doubles(void) { return QUICK_WS_DOUBLES; }
CASADI_SYMBOL_EXPORT size_t satmpc_quick_work_ints(void) { return (size_t)SZ_IW + 1; }

typedef int (*satmpc_fn_t)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);

static int satmpc_call(satmpc_fn_t f, int (*checkout)(void), void (*release)(int),
                       const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w) {
  int mem = checkout();
  int flag = f(arg, res, iw, w, mem);
  release(mem);
  return flag;
}
#define CALL(name, a, r) satmpc_call(name, name##_checkout, name##_release, a, r, s->iw, s->casadi_w)

static double satmpc_sum_viol(int n, const double *z, const double *lb, const double *ub) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) {
    if (z[i] > ub[i]) s += z[i] - ub[i];
    if (z[i] < lb[i]) s += lb[i] - z[i];
  }
  return s;
}

static double satmpc_max_viol(int n, const double *z, const double *lb, const double *ub) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) {
    s = fmax(s, z[i] - ub[i]);
    s = fmax(s, lb[i] - z[i]);
  }
  return s;
}

static double satmpc_norm_inf(int n, const double *x) {
  double s = 0.0;
  for (int i = 0; i < n; ++i) s = fmax(s, fabs(x[i]));
  return s;
}

/* Condense the QP  min 1/2 dx'B dx + gf'dx,  J dx in [lbg, ubg] - g,  dx in [lbx, ubx] - w,
   whose first NXS rows of J are the dynamics, solve it with the dense conic, and return the
   multiple-shooting dx and multipliers (dlam: NW bounds, then NG constraints). Its data
   are the workspace's (B, gf, J, lbdz, ubdz in; dx, dlam out). Returns the QP solver's
   flag: sqpmethod goes on with the QP's answer whatever it says (a failed QP's partial
   answer is its step), and so does this loop; the caller counts the failures. */
static int satmpc_qp(quick_ws *s) {
  const double *B = s->B, *gf = s->gf, *J = s->J, *lbdz = s->lbdz, *ubdz = s->ubdz;
  double *dx = s->dx, *dlam = s->dlam, *T = s->T, *t0 = s->t0, *Hc = s->Hc, *gc = s->gc;
  double *Ac = s->Ac, *lba = s->lba, *uba = s->uba, *lbu = s->lbu, *ubu = s->ubu;
  double *du = s->du, *lam_a = s->lam_a, *lam_u = s->lam_u, *BT = s->BT, *tmp = s->tmp;
  int i, j, k, c, flag;
  /* dx = T du + t0, rows in w's order */
  for (i = 0; i < NW; ++i) {
    for (j = 0; j < NU; ++j) T[i * NU + j] = 0.0;
    t0[i] = 0.0;
  }
  for (i = 0; i < NW; ++i) {
    int r = ROW_OF[i];
    if (r < 0) { /* an input: its own column */
      T[i * NU + UCOL_OF[i]] = 1.0;
      continue;
    }
    /* J[r, i] = 1 and J[r, c] = 0 for c > i: dx_i = (lbg - g)_r - sum_{c<i} J[r,c] dx_c */
    t0[i] = lbdz[NW + r];
    for (c = 0; c < i; ++c) {
      double a = J[r * NW + c];
      if (a == 0.0) continue;
      for (j = 0; j < NU; ++j) T[i * NU + j] -= a * T[c * NU + j];
      t0[i] -= a * t0[c];
    }
  }
  /* Hc = T' B T, gc = T' (B t0 + gf); B in CasADi's compressed columns (H_COLIND, H_ROW) */
  for (i = 0; i < NW * NU; ++i) BT[i] = 0.0;
  for (i = 0; i < NW; ++i) tmp[i] = gf[i];
  for (c = 0; c < NW; ++c) {
    for (k = H_COLIND[c]; k < H_COLIND[c + 1]; ++k) {
      int r = H_ROW[k];
      double b = B[k];
      for (j = 0; j < NU; ++j) BT[r * NU + j] += b * T[c * NU + j];
      tmp[r] += b * t0[c];
    }
  }
  for (i = 0; i < NU * NU; ++i) Hc[i] = 0.0;
  for (i = 0; i < NU; ++i) gc[i] = 0.0;
  for (c = 0; c < NW; ++c) {
    for (i = 0; i < NU; ++i) {
      double a = T[c * NU + i];
      if (a == 0.0) continue;
      for (j = 0; j < NU; ++j) Hc[j * NU + i] += a * BT[c * NU + j]; /* column-major */
      gc[i] += a * tmp[c];
    }
  }
  /* general rows: the states' bounds, then the constraints past the dynamics */
  for (k = 0; k < NXS; ++k) {
    int v = X_INDEX[k];
    for (j = 0; j < NU; ++j) Ac[j * NA + k] = T[v * NU + j];
    lba[k] = lbdz[v] - t0[v];
    uba[k] = ubdz[v] - t0[v];
  }
  for (k = 0; k < NG - NXS; ++k) {
    int r = NXS + k;
    double s0 = 0.0;
    for (c = 0; c < NW; ++c) s0 += J[r * NW + c] * t0[c];
    for (j = 0; j < NU; ++j) {
      double sj = 0.0;
      for (c = 0; c < NW; ++c) sj += J[r * NW + c] * T[c * NU + j];
      Ac[j * NA + NXS + k] = sj;
    }
    lba[NXS + k] = lbdz[NW + r] - s0;
    uba[NXS + k] = ubdz[NW + r] - s0;
  }
  for (j = 0; j < NU; ++j) {
    lbu[j] = lbdz[U_INDEX[j]];
    ubu[j] = ubdz[U_INDEX[j]];
    du[j] = 0.0;
    lam_u[j] = 0.0;
  }
  for (k = 0; k < NA; ++k) lam_a[k] = 0.0;
  {
    const casadi_real *arg[QP_SZ_ARG];
    casadi_real *res[QP_SZ_RES];
    for (i = 0; i < QP_SZ_ARG; ++i) arg[i] = 0;
    for (i = 0; i < QP_SZ_RES; ++i) res[i] = 0;
    arg[0] = Hc; arg[1] = gc; arg[2] = Ac; arg[3] = lba; arg[4] = uba; arg[5] = lbu;
    arg[6] = ubu;
    res[0] = du; res[2] = lam_a; res[3] = lam_u;
    flag = CALL(satmpc_cqp, arg, res);
  }
  /* back to multiple shooting */
  for (i = 0; i < NW; ++i) {
    double si = t0[i];
    for (j = 0; j < NU; ++j) si += T[i * NU + j] * du[j];
    dx[i] = si;
    dlam[i] = 0.0;
  }
  for (j = 0; j < NU; ++j) dlam[U_INDEX[j]] = lam_u[j];
  for (k = 0; k < NXS; ++k) dlam[X_INDEX[k]] = lam_a[k];
  for (k = 0; k < NG - NXS; ++k) dlam[NW + NXS + k] = lam_a[NXS + k];
  /* dynamics multipliers: stationarity B dx + gf + J' dlam_g + dlam_x = 0 in the states,
     from the last state back (row r of the dynamics has its unit entry at column
     STATE_OF_ROW[r]; only rows r' >= r touch that column besides r itself) */
  for (i = 0; i < NW; ++i) tmp[i] = 0.0; /* B dx */
  for (c = 0; c < NW; ++c)
    for (k = H_COLIND[c]; k < H_COLIND[c + 1]; ++k) tmp[H_ROW[k]] += B[k] * dx[c];
  for (k = NXS - 1; k >= 0; --k) {
    int v = STATE_OF_ROW[k];
    double sk = gf[v] + dlam[v] + tmp[v];
    for (int r = 0; r < NG; ++r) {
      if (r == k) continue;
      double a = J[r * NW + v];
      if (a != 0.0) sk += a * dlam[NW + r];
    }
    dlam[NW + k] = -sk;
  }
  return flag;
}

/* sqpmethod's loop from w0 at parameter p: the last iterate into z_out (QUICK_OK, or
 * QUICK_EVAL_FAILED with the iterate where an evaluation failed), its iterations into
 * *iters and the QPs whose solver reported a failure into *qp_failures. */
static int quick_sqp(quick_ws *s, const double *w0, const double *p, double *z_out, int *iters,
                     int *qp_failures) {
  double *z = s->z, *lam = s->lam, *gf = s->gf, *J = s->J, *B = s->B, *gLag = s->gLag;
  double *dx = s->dx, *dlam = s->dlam, *lbdz = s->lbdz, *ubdz = s->ubdz, *zc = s->zc;
  double f = 0.0, fc = 0.0, sigma = 0.0, one = 1.0;
  int iter_count = 0, i, flag = QUICK_OK;
  *qp_failures = 0;
  const casadi_real *arg[ARG_MAX];
  casadi_real *res[RES_MAX];
  memcpy(z, w0, sizeof(double) * NW);
  memset(lam, 0, sizeof(double) * (NW + NG));
  memset(dx, 0, sizeof(double) * NW);
  while (1) {
    for (i = 0; i < ARG_MAX; ++i) arg[i] = 0;
    for (i = 0; i < RES_MAX; ++i) res[i] = 0;
    arg[0] = z; arg[1] = p;
    res[0] = &f; res[1] = gf; res[2] = z + NW; res[3] = J;
    if (CALL(satmpc_fgj, arg, res)) { flag = QUICK_EVAL_FAILED; break; }
    /* gradient of the Lagrangian */
    for (i = 0; i < NW; ++i) {
      double t = gf[i];
      for (int r = 0; r < NG; ++r) t += J[r * NW + i] * lam[NW + r];
      gLag[i] = t + lam[i];
    }
    double pr_inf = satmpc_max_viol(NW + NG, z, LBZ, UBZ);
    double du_inf = satmpc_norm_inf(NW, gLag);
    double dx_norminf = satmpc_norm_inf(NW, dx);
    if (pr_inf < TOL_PR && du_inf < TOL_DU) break;
    if (iter_count >= MAX_ITER) break;
    if (iter_count >= 1 && dx_norminf <= MIN_STEP) break;
    arg[0] = z; arg[1] = p; arg[2] = &one; arg[3] = lam + NW;
    res[0] = B; res[1] = 0; res[2] = 0; res[3] = 0;
    if (CALL(satmpc_hess, arg, res)) { flag = QUICK_EVAL_FAILED; break; }
    for (i = 0; i < NW + NG; ++i) {
      lbdz[i] = LBZ[i] - z[i];
      ubdz[i] = UBZ[i] - z[i];
    }
    memcpy(dlam, lam, sizeof(double) * (NW + NG));
    memset(dx, 0, sizeof(double) * NW);
    iter_count++;
    if (satmpc_qp(s) != 0) ++*qp_failures;
    sigma = fmax(sigma, 1.01 * satmpc_norm_inf(NW + NG, dlam));
    double l1_infeas = satmpc_sum_viol(NW + NG, z, LBZ, UBZ);
    double l1 = f + sigma * l1_infeas;
    double F_sens = 0.0;
    for (i = 0; i < NW; ++i) F_sens += dx[i] * gf[i];
    double tl1 = F_sens - sigma * l1_infeas;
    double t = 1.0;
    int ls_iter = 0;
    while (1) {
      ls_iter++;
      for (i = 0; i < NW; ++i) zc[i] = z[i] + t * dx[i];
      arg[0] = zc; arg[1] = p; arg[2] = 0; arg[3] = 0;
      res[0] = &fc; res[1] = zc + NW; res[2] = 0; res[3] = 0;
      if (CALL(satmpc_fg, arg, res)) {
        if (ls_iter == MAX_ITER_LS) break;
        t = 0.8 * t;
        continue;
      }
      double l1_cand = fc + sigma * satmpc_sum_viol(NW + NG, zc, LBZ, UBZ);
      if (l1_cand <= l1 + t * 0.0001 * tl1) break;
      if (ls_iter == MAX_ITER_LS) break;
      t = 0.8 * t;
    }
    for (i = 0; i < NW + NG; ++i) lam[i] = (1 - t) * lam[i] + t * dlam[i];
    for (i = 0; i < NW; ++i) {
      dx[i] *= t;
      z[i] += dx[i];
    }
  }
  memcpy(z_out, z, sizeof(double) * NW);
  *iters = iter_count;
  return flag;
}

CASADI_SYMBOL_EXPORT int satmpc_quick_sqp(const double *w0, const double *p, double *z_out,
                                          int *iters, double *work, casadi_int *iwork,
                                          int *qp_failures) {
  quick_ws s;
  quick_carve(&s, work, iwork);
  return quick_sqp(&s, w0, p, z_out, iters, qp_failures);
}

/* x(0) = x0, x(k+1) = f(x(k), u(k)) through the model's generated map; 1 where a state
 * left the finite numbers (the rest is then not computed) or the map failed. */
static int satmpc_rollout(quick_ws *s, const double *x0, const double *u, double *xs) {
  const casadi_real *arg[ARG_MAX];
  casadi_real *res[RES_MAX];
  memcpy(xs, x0, sizeof(double) * QT_NX);
  for (int k = 0; k < QT_N; ++k) {
    for (int i = 0; i < ARG_MAX; ++i) arg[i] = 0;
    for (int i = 0; i < RES_MAX; ++i) res[i] = 0;
    arg[0] = xs + k * QT_NX;
    arg[1] = u + k * QT_NM;
    res[0] = xs + (k + 1) * QT_NX;
    if (CALL(satmpc_qdyn, arg, res)) return 1;
    for (int i = 0; i < QT_NX; ++i)
      if (!isfinite(xs[(k + 1) * QT_NX + i])) return 1;
  }
  return 0;
}

/* quick.violation: the largest violation of x(1..N) in X and of x(N)'P x(N) <= alpha
 * (the quadratic form summed in problem.in_terminal_set's order). */
static double satmpc_violation(const double *xs) {
  const double *x = xs + QT_N * QT_NX;
  double q = 0.0;
  for (int c = 0; c < QT_NX; ++c) {
    double t = 0.0;
    for (int r = 0; r < QT_NX; ++r) t += x[r] * PMAT[r * QT_NX + c];
    q += t * x[c];
  }
  double v = q - ALPHA;
  if (!isfinite(v)) return INFINITY;
  for (int k = 1; k <= QT_N; ++k)
    for (int i = 0; i < QT_NX; ++i) {
      v = fmax(v, X_MIN[i] - xs[k * QT_NX + i]);
      v = fmax(v, xs[k * QT_NX + i] - X_MAX[i]);
    }
  return v;
}

/* The whole quick test (SqpFeasibility.test) in one call: the guess (the rollout of
 * u = 0), the SQP, its inputs clipped to U, their rollout (the certificate) and its
 * largest violation. Returns QUICK_OK with u, xs and *viol set (a certificate that leaves
 * the finite numbers has *viol = INFINITY); QUICK_GUESS_NOT_FINITE where the guess left
 * the finite numbers (the caller then tests in Python, which knows the model's errors);
 * QUICK_INPUTS_NOT_FINITE where the SQP's inputs are not finite ("unsure", as in Python);
 * QUICK_EVAL_FAILED where an evaluation of the SQP failed. */
CASADI_SYMBOL_EXPORT int satmpc_quick_test(const double *x0, double *u, double *xs, int *iters,
                                           double *viol, double *work, casadi_int *iwork,
                                           int *qp_failures) {
  quick_ws ws, *s = &ws;
  quick_carve(s, work, iwork);
  double *wz = s->wz, *u0 = s->u0;
  int code = QUICK_OK;
  memset(u0, 0, sizeof(double) * QT_N * QT_NM);
  *qp_failures = 0;
  if (satmpc_rollout(s, x0, u0, xs)) return QUICK_GUESS_NOT_FINITE;
  for (int k = 0; k < QT_N; ++k) { /* Layout.join: block k is u(k), then x(k+1) */
    for (int j = 0; j < QT_NM; ++j) wz[k * (QT_NM + QT_NX) + j] = 0.0;
    for (int i = 0; i < QT_NX; ++i) wz[k * (QT_NM + QT_NX) + QT_NM + i] = xs[(k + 1) * QT_NX + i];
  }
  if (quick_sqp(s, wz, x0, wz, iters, qp_failures) != QUICK_OK) return QUICK_EVAL_FAILED;
  for (int k = 0; k < QT_N && code == QUICK_OK; ++k)
    for (int j = 0; j < QT_NM; ++j) {
      double v = wz[k * (QT_NM + QT_NX) + j]; /* np.clip: NaN stays NaN, inf is clipped */
      if (!isnan(v)) v = v < U_MIN[j] ? U_MIN[j] : (v > U_MAX[j] ? U_MAX[j] : v);
      if (!isfinite(v)) {
        code = QUICK_INPUTS_NOT_FINITE;
        break;
      }
      u[k * QT_NM + j] = v;
    }
  if (code == QUICK_OK) *viol = satmpc_rollout(s, x0, u, xs) ? INFINITY : satmpc_violation(xs);
  return code;
}
