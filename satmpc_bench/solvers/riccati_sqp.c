/* What this file needs before it (CasADi's generated code for the problem, the stage
 * function satmpc_rstage and the model's map satmpc_rdyn, and the problem's macros and
 * arrays, which riccati.py writes) and what it provides: riccati_sqp.h. */
#include "riccati_sqp.h"
#include <math.h>
#include <string.h>

/* satmpc-bench: SQP on the multiple-shooting OCP with each QP solved by a primal-dual
 * interior point method whose Newton systems are solved by a Riccati recursion over the
 * stages (see riccati.py). Exported with CasADi's calling convention, so that
 * casadi.external and the closed loop in C call it as they call a generated solver:
 * (w0, p, lam_w0, lam_g0) -> (w, g, lam_w, lam_g, [primal, dual infeasibility]). */

#define NZ (NX + NM)

/* What the internal steps return. The SQP (satmpc_riccati_body) handles each alike by
 * its place: any code but RQ_OK from the predicted active set (rq_qp_active) hands the
 * QP to the interior point method (rq_qp); any from rq_qp, or RQ_EVAL_FAILED /
 * RQ_NOT_FINITE from the evaluation, stops the SQP unconverged (its kkt output then says
 * so: the caller's next solver answers); from a line-search trial (rq_trial) the step is
 * shortened. The caller sees only converged or not; the codes say why, for a reader and
 * a debugger. */
enum rq_code {
  RQ_OK = 0,
  RQ_NOT_POSITIVE_DEFINITE = -1, /* a reduced Hessian (a Cholesky) is not positive definite */
  RQ_TERMINAL_ROW_SINGULAR = -3, /* the held terminal row's Schur complement is zero */
  RQ_BOUNDS_NOT_MET = -4,        /* the held variables missed their bounds (multipliers) */
  RQ_ACTIVE_SET_CYCLING = -5,    /* the active set still changing after ACT_ROUNDS rounds */
  RQ_RESIDUAL_TOO_LARGE = -8,    /* the predicted active set's answer fails the QP's test */
  RQ_NOT_FINITE = -9,            /* a residual, constraint or objective left the numbers */
  RQ_ITERATION_LIMIT = -10,      /* the interior point method reached IPM_MAX_ITER */
  RQ_EVAL_FAILED = -11           /* a generated function (stage, map) returned non-zero */
};
/* max/min without libm's NaN rules (not inlined at -O3): NaNs are tested for explicitly */
#define RQ_MAX(a, b) ((a) > (b) ? (a) : (b))
#define RQ_MIN(a, b) ((a) < (b) ? (a) : (b))
#define NDYN (NH * NX)

/* One stage: x+ = f(x, u), A = df/dx, B = df/du (column-major), H = the Hessian in
 * z = (x, u) of -nu'f (column-major, symmetric). */
static int rq_stage(const double *x, const double *u, const double *nu, double *f, double *A,
                    double *B, double *H, casadi_int *iw, casadi_real *wk) {
  const casadi_real *arg[RS_ARG];
  casadi_real *res[RS_RES];
  arg[0] = x;
  arg[1] = u;
  arg[2] = nu;
  res[0] = f;
  res[1] = A;
  res[2] = B;
  res[3] = H;
  return satmpc_rstage(arg, res, iw, wk, 0);
}

static int rq_map(const double *x, const double *u, double *f, casadi_int *iw, casadi_real *wk) {
  const casadi_real *arg[RD_ARG];
  casadi_real *res[RD_RES];
  arg[0] = x;
  arg[1] = u;
  res[0] = f;
  return satmpc_rdyn(arg, res, iw, wk, 0);
}

/* x'Mx summed in a fixed order, M row-major n x n. */
static double rq_quad(const double *M, const double *x, int n) {
  double s = 0.0;
  for (int c = 0; c < n; ++c) {
    double t = 0.0;
    for (int r = 0; r < n; ++r) t += x[r] * M[r * n + c];
    s += t * x[c];
  }
  return s;
}

/* y = M x, M row-major n x n (symmetric here). */
static void rq_mv(const double *M, const double *x, double *y, int n) {
  for (int r = 0; r < n; ++r) {
    double s = 0.0;
    for (int c = 0; c < n; ++c) s += M[r * n + c] * x[c];
    y[r] = s;
  }
}

static const double *rq_u(const double *w, int k) { return w + k * NZ; }
/* x(k), k = 1..N (x(0) is the parameter). */
static const double *rq_x(const double *w, const double *p, int k) {
  return k == 0 ? p : w + (k - 1) * NZ + NM;
}

/* In-place Cholesky of an n x n SPD matrix (row-major, lower triangle used): RQ_OK or
 * RQ_NOT_POSITIVE_DEFINITE. */
static int rq_chol(double *L, int n) {
  for (int j = 0; j < n; ++j) {
    double s = L[j * n + j];
    for (int k = 0; k < j; ++k) s -= L[j * n + k] * L[j * n + k];
    if (!(s > 0.0)) return RQ_NOT_POSITIVE_DEFINITE;
    s = sqrt(s);
    L[j * n + j] = s;
    for (int i = j + 1; i < n; ++i) {
      double t = L[i * n + j];
      for (int k = 0; k < j; ++k) t -= L[i * n + k] * L[j * n + k];
      L[i * n + j] = t / s;
    }
  }
  return RQ_OK;
}

/* Solve (L L') x = b in place. */
static void rq_chol_solve(const double *L, double *b, int n) {
  for (int i = 0; i < n; ++i) {
    double s = b[i];
    for (int k = 0; k < i; ++k) s -= L[i * n + k] * b[k];
    b[i] = s / L[i * n + i];
  }
  for (int i = n - 1; i >= 0; --i) {
    double s = b[i];
    for (int k = i + 1; k < n; ++k) s -= L[k * n + i] * b[k];
    b[i] = s / L[i * n + i];
  }
}

/* The workspace of one solve (doubles; the caller's work vector). Per stage: the model's
 * map f, its Jacobians A, B and the Lagrangian's Hessian H; the residuals c = f - x(k+1);
 * the Riccati matrices P, vectors pv, the inverse L of each reduced input Hessian, the
 * gains K, Qux and kk. Per variable of w: the QP step d, slacks sl/su and multipliers
 * tl/tu of its lower/upper bound, their Newton steps and the barrier's diagonal Dg.
 * One table, RQ_WS_FIELDS: each field and its number of doubles, in the order they are
 * carved from the work vector; WS_DOUBLES, the struct rq_ws and rq_carve are all made
 * from it, so they cannot disagree. After them: the nested functions' work (NESTED_W). */
#define RQ_WS_FIELDS(X) \
  X(f, NH * NX) \
  X(A, NH * NX * NX) \
  X(B, NH * NX * NM) \
  X(H, NH * NZ * NZ) \
  X(c, NH * NX) \
  X(gf, NW) \
  X(wc, NW) \
  X(lw, NW) \
  X(lg, NG) \
  X(wt, NW) \
  X(ft, NH * NX) \
  X(P, (NH + 1) * NX * NX) \
  X(pv, (NH + 1) * NX) \
  X(L, NH * NM * NM) \
  X(K, NH * NM * NX) \
  X(Qux, NH * NM * NX) \
  X(kk, NH * NM) \
  X(Dg, NW) \
  X(rho, NW) \
  X(rd, NW) \
  X(re, NH * NX) \
  X(d, NW) \
  X(nu, NH * NX) \
  X(sl, NW) \
  X(su, NW) \
  X(tl, NW) \
  X(tu, NW) \
  X(lbd, NW) \
  X(ubd, NW) \
  X(dd, NW) \
  X(dnu, NH * NX) \
  X(dsl, NW) \
  X(dsu, NW) \
  X(dtl, NW) \
  X(dtu, NW) \
  X(asl, NW) \
  X(asu, NW) \
  X(atl, NW) \
  X(atu, NW) \
  X(tmp, 2 * NZ * NZ) \
  X(tmp2, 2 * NW) \
  X(aT, NX) \
  X(HN, NX * NX) \
  X(dd2, NW) \
  X(dnu2, NH * NX) \
  X(e2, NW) \
  X(z2, NH * NX) \

#define RQ_FIELD(name, count) double *name;
typedef struct {
  RQ_WS_FIELDS(RQ_FIELD)
  double *nested;
} rq_ws;
#undef RQ_FIELD

#define RQ_COUNT(name, count) +(count)
#define WS_DOUBLES (0 RQ_WS_FIELDS(RQ_COUNT))

static void rq_carve(rq_ws *s, double *w) {
#define TAKE(field, count) s->field = w, w += (count);
  RQ_WS_FIELDS(TAKE)
  s->nested = w;
#undef TAKE
}

/* Riccati factorisation of the QP's Newton system: stage Hessians H (with cost) plus the
 * barrier's diagonal Dg (the terminal row is handled apart, see rq_qp). RQ_OK, or
 * RQ_NOT_POSITIVE_DEFINITE (a stage's reduced Hessian is not). reg is added to the whole
 * diagonal. */
static int rq_factor(rq_ws *s, double reg) {
  double *PN = s->P + NH * NX * NX;
  /* P_N = H_N (the terminal Hessian, row-major) + diag */
  for (int r = 0; r < NX; ++r)
    for (int c = 0; c < NX; ++c) {
      double v = s->HN[r * NX + c];
      if (r == c) v += s->Dg[(NH - 1) * NZ + NM + r] + reg;
      PN[r * NX + c] = v;
    }
  for (int k = NH - 1; k >= 0; --k) {
    const double *A = s->A + k * NX * NX, *B = s->B + k * NX * NM, *H = s->H + k * NZ * NZ;
    const double *Pn = s->P + (k + 1) * NX * NX;
    double *PA = s->tmp, *PB = s->tmp + NX * NX;
    double *L = s->L + k * NM * NM, *K = s->K + k * NM * NX, *Qux = s->Qux + k * NM * NX;
    /* PA = P A, PB = P B (row-major results; A, B column-major) */
    for (int r = 0; r < NX; ++r) {
      for (int c = 0; c < NX; ++c) {
        double v = 0.0;
        for (int i = 0; i < NX; ++i) v += Pn[r * NX + i] * A[i + c * NX];
        PA[r * NX + c] = v;
      }
      for (int c = 0; c < NM; ++c) {
        double v = 0.0;
        for (int i = 0; i < NX; ++i) v += Pn[r * NX + i] * B[i + c * NX];
        PB[r * NM + c] = v;
      }
    }
    /* Quu = Huu + B'PB (+ barrier, reg); Qux = Hux + B'PA */
    for (int r = 0; r < NM; ++r) {
      for (int c = 0; c < NM; ++c) {
        double v = H[(NX + r) + (NX + c) * NZ];
        for (int i = 0; i < NX; ++i) v += B[i + r * NX] * PB[i * NM + c];
        L[r * NM + c] = v;
      }
      L[r * NM + r] += s->Dg[k * NZ + r] + reg;
      for (int c = 0; c < NX; ++c) {
        double v = H[(NX + r) + c * NZ];
        for (int i = 0; i < NX; ++i) v += B[i + r * NX] * PA[i * NX + c];
        Qux[r * NX + c] = v;
      }
    }
    if (rq_chol(L, NM) != RQ_OK) return RQ_NOT_POSITIVE_DEFINITE;
    /* L <- Quu^-1 (kept for the solves), K = -Quu^-1 Qux */
    double inv[NM * NM];
    for (int c = 0; c < NM; ++c) {
      double col[NM];
      for (int r = 0; r < NM; ++r) col[r] = r == c ? 1.0 : 0.0;
      rq_chol_solve(L, col, NM);
      for (int r = 0; r < NM; ++r) inv[r * NM + c] = col[r];
    }
    memcpy(L, inv, sizeof inv);
    for (int r = 0; r < NM; ++r)
      for (int c = 0; c < NX; ++c) {
        double v = 0.0;
        for (int i = 0; i < NM; ++i) v -= inv[r * NM + i] * Qux[i * NX + c];
        K[r * NX + c] = v;
      }
    if (k == 0) break;
    /* P_k = Hxx + A'PA + Dg_x + Qux'K */
    double *Pk = s->P + k * NX * NX;
    for (int r = 0; r < NX; ++r)
      for (int c = 0; c <= r; ++c) {
        double v = H[r + c * NZ];
        for (int i = 0; i < NX; ++i) v += A[i + r * NX] * PA[i * NX + c];
        for (int i = 0; i < NM; ++i) v += Qux[i * NX + r] * K[i * NX + c];
        Pk[r * NX + c] = v;
        Pk[c * NX + r] = v;
      }
    for (int r = 0; r < NX; ++r) Pk[r * NX + r] += s->Dg[(k - 1) * NZ + NM + r] + reg;
  }
  return RQ_OK;
}

/* Solve the factorised system for the gradient rho and the dynamics' right-hand sides
 * -re: fills dd (the step in w) and dnu (the step in the dynamics' multipliers). */
static void rq_solve(rq_ws *s, const double *rho, const double *re, double *dd, double *dnu) {
  double *pN = s->pv + NH * NX;
  for (int r = 0; r < NX; ++r) pN[r] = rho[(NH - 1) * NZ + NM + r];
  for (int k = NH - 1; k >= 0; --k) {
    const double *A = s->A + k * NX * NX, *B = s->B + k * NX * NM;
    const double *Pn = s->P + (k + 1) * NX * NX, *pn = s->pv + (k + 1) * NX;
    const double *L = s->L + k * NM * NM, *Qux = s->Qux + k * NM * NX;
    double *kk = s->kk + k * NM;
    double Pcp[NX];
    for (int r = 0; r < NX; ++r) {
      double v = pn[r];
      for (int i = 0; i < NX; ++i) v -= Pn[r * NX + i] * re[k * NX + i];
      Pcp[r] = v; /* P c + p with c = -re */
    }
    double qu[NM];
    for (int r = 0; r < NM; ++r) {
      double v = rho[k * NZ + r];
      for (int i = 0; i < NX; ++i) v += B[i + r * NX] * Pcp[i];
      qu[r] = v;
    }
    for (int r = 0; r < NM; ++r) {
      double v = 0.0;
      for (int i = 0; i < NM; ++i) v -= L[r * NM + i] * qu[i];
      kk[r] = v;
    }
    if (k == 0) break;
    double *pk = s->pv + k * NX;
    for (int r = 0; r < NX; ++r) {
      double v = rho[(k - 1) * NZ + NM + r];
      for (int i = 0; i < NX; ++i) v += A[i + r * NX] * Pcp[i];
      for (int i = 0; i < NM; ++i) v += Qux[i * NX + r] * kk[i];
      pk[r] = v;
    }
  }
  double dx[NX], dxn[NX];
  for (int r = 0; r < NX; ++r) dx[r] = 0.0;
  for (int k = 0; k < NH; ++k) {
    const double *A = s->A + k * NX * NX, *B = s->B + k * NX * NM, *K = s->K + k * NM * NX;
    double *du = dd + k * NZ;
    for (int r = 0; r < NM; ++r) {
      double v = s->kk[k * NM + r];
      for (int i = 0; i < NX; ++i) v += K[r * NX + i] * dx[i];
      du[r] = v;
    }
    for (int r = 0; r < NX; ++r) {
      double v = -re[k * NX + r];
      for (int i = 0; i < NX; ++i) v += A[r + i * NX] * dx[i];
      for (int i = 0; i < NM; ++i) v += B[r + i * NX] * du[i];
      dxn[r] = v;
    }
    const double *Pn = s->P + (k + 1) * NX * NX, *pn = s->pv + (k + 1) * NX;
    for (int r = 0; r < NX; ++r) {
      double v = pn[r];
      for (int i = 0; i < NX; ++i) v += Pn[r * NX + i] * dxn[i];
      dnu[k * NX + r] = -v;
      dd[k * NZ + NM + r] = dxn[r];
      dx[r] = dxn[r];
    }
  }
}

/* r_d = H d + g + E'nu + (tu - tl) + tT aT, r_e = E d - c (the QP's residuals). */
static void rq_residuals(rq_ws *s, double tT) {
  for (int k = 0; k < NH; ++k) {
    const double *A = s->A + k * NX * NX, *B = s->B + k * NX * NM, *H = s->H + k * NZ * NZ;
    const double *nu = s->nu + k * NX;
    const double *dxk = k == 0 ? NULL : s->d + (k - 1) * NZ + NM;
    const double *du = s->d + k * NZ;
    for (int r = 0; r < NM; ++r) {
      double v = s->gf[k * NZ + r] + s->tu[k * NZ + r] - s->tl[k * NZ + r];
      for (int c = 0; c < NM; ++c) v += H[(NX + r) + (NX + c) * NZ] * du[c];
      if (dxk)
        for (int c = 0; c < NX; ++c) v += H[(NX + r) + c * NZ] * dxk[c];
      for (int i = 0; i < NX; ++i) v -= B[i + r * NX] * nu[i];
      s->rd[k * NZ + r] = v;
    }
    if (k > 0) {
      double *rx = s->rd + (k - 1) * NZ + NM; /* x(k) */
      for (int r = 0; r < NX; ++r) {
        double v = 0.0;
        for (int c = 0; c < NX; ++c) v += H[r + c * NZ] * dxk[c];
        for (int c = 0; c < NM; ++c) v += H[r + (NX + c) * NZ] * du[c];
        for (int i = 0; i < NX; ++i) v -= A[i + r * NX] * nu[i];
        rx[r] += v;
      }
    }
    /* x(k+1): its own gradient, bounds and nu(k) (the stage k+1 terms come next) */
    double *rx = s->rd + k * NZ + NM;
    int i0 = k * NZ + NM;
    for (int r = 0; r < NX; ++r) rx[r] = s->gf[i0 + r] + s->tu[i0 + r] - s->tl[i0 + r] + nu[r];
    /* dynamics */
    const double *dxn = s->d + k * NZ + NM;
    for (int r = 0; r < NX; ++r) {
      double v = dxn[r] - s->c[k * NX + r];
      if (dxk)
        for (int i = 0; i < NX; ++i) v -= A[r + i * NX] * dxk[i];
      for (int i = 0; i < NM; ++i) v -= B[r + i * NX] * du[i];
      s->re[k * NX + r] = v;
    }
  }
  /* terminal: HN dx(N) + tT aT */
  double *rx = s->rd + (NH - 1) * NZ + NM;
  const double *dxN = s->d + (NH - 1) * NZ + NM;
  for (int r = 0; r < NX; ++r) {
    double v = tT * s->aT[r];
    for (int c = 0; c < NX; ++c) v += s->HN[r * NX + c] * dxN[c];
    rx[r] += v;
  }
}

static double rq_amax(const double *v, int n) {
  double m = 0.0;
  for (int i = 0; i < n; ++i) m = RQ_MAX(m, fabs(v[i]));
  return m;
}

/* Largest step in (0, 1] keeping v + a dv >= 0 where mask holds. */
static double rq_step(const double *v, const double *dv, const signed char *mask, int n,
                      double amax) {
  for (int i = 0; i < n; ++i)
    if (mask[i] && dv[i] < 0.0) amax = RQ_MIN(amax, -v[i] / dv[i]);
  return amax;
}

/* The QP's residual scales: the gradient's (sc_d), the bounds' (sc_s), the iterate's (sc_e),
   each at least 1. The tests are relative to them: the cart-pendulum's gradients are ~1e3,
   van de Vusse's heat input ~1e4, so an absolute 1e-12 is below their rounding. */
static void rq_scales(const rq_ws *s, double *sc_d, double *sc_s, double *sc_e) {
  *sc_d = *sc_s = *sc_e = 1.0;
  for (int i = 0; i < NW; ++i) {
    *sc_d = RQ_MAX(*sc_d, fabs(s->gf[i]));
    if (HAS_LB[i]) *sc_s = RQ_MAX(*sc_s, fabs(LBW[i]));
    if (HAS_UB[i]) *sc_s = RQ_MAX(*sc_s, fabs(UBW[i]));
    *sc_e = RQ_MAX(*sc_e, fabs(s->wc[i]));
  }
  *sc_s = RQ_MAX(*sc_s, fabs(ALPHA));
}

/* The QP by its predicted active set, tried before the interior point method: the bounds
 * whose multipliers in lam_w are nonzero (beyond ACT_THR of the data's scale) held at
 * their bounds, the terminal row held at its bound where its multiplier is, every other
 * bound left out; the equality-constrained QP this leaves is solved by the method of
 * multipliers on one Riccati factorisation (the held bounds as a quadratic penalty of
 * weight ACT_W times the Hessians' largest diagonal entry, their multipliers updated until
 * the held variables meet their bounds to ACT_TOL), the terminal row exactly by its Schur
 * complement as in rq_qp. The answer counts only where it is the QP's solution: every
 * left-out bound met, every held bound's multiplier of the right sign, the QP's residuals
 * (rq_residuals, the held variables exactly at their bounds) within IPM_LOOSE times the
 * interior point method's tests; else -1 and rq_qp solves the QP. In a warm solve the
 * multipliers are the previous QP's (or the shifted solution's), whose active set the
 * next QP mostly keeps: one factorisation and a few solves instead of 4-6 interior point
 * iterations of a factorisation and three solves each. */
/* How many QPs each method answered in this process (satmpc_riccati_counts: the bench's
   and the tests' view of how often the prediction holds; relaxed atomics, as Dask's
   threads may solve at once). */
static long long rq_count_active = 0, rq_count_interior = 0;
CASADI_SYMBOL_EXPORT void satmpc_riccati_counts(long long *out) {
  out[0] = __atomic_load_n(&rq_count_active, __ATOMIC_RELAXED);
  out[1] = __atomic_load_n(&rq_count_interior, __ATOMIC_RELAXED);
}
static int rq_qp_active(rq_ws *s, double bT, double *tT_out) {
  double sc_d, sc_s, sc_e, hmax = 1.0;
  rq_scales(s, &sc_d, &sc_s, &sc_e);
  for (int k = 0; k < NH; ++k)
    for (int j = 0; j < NZ; ++j) hmax = RQ_MAX(hmax, fabs(s->H[k * NZ * NZ + j + j * NZ]));
  for (int r = 0; r < NX; ++r) hmax = RQ_MAX(hmax, fabs(s->HN[r * NX + r]));
  const double thr = ACT_THR * sc_d, W = ACT_W * hmax;
  signed char act[NW];
  double target[NW];
  double *re0 = s->tmp2, *lam = s->atl, *dd = s->dd, *dnu = s->dnu;
  for (int i = 0; i < NW; ++i) {
    act[i] = (HAS_UB[i] && s->lw[i] > thr) ? 1 : (HAS_LB[i] && s->lw[i] < -thr) ? -1 : 0;
    lam[i] = act[i] ? s->lw[i] : 0.0;
  }
  int actT = s->lg[NDYN] > thr;
  for (int i = 0; i < NDYN; ++i) re0[i] = -s->c[i]; /* the residual E d - c at d = 0 */
  for (int round = 0; round < ACT_ROUNDS; ++round) {
    for (int i = 0; i < NW; ++i) {
      target[i] = act[i] > 0 ? s->ubd[i] : act[i] < 0 ? s->lbd[i] : 0.0;
      s->Dg[i] = act[i] ? W : 0.0;
    }
    if (rq_factor(s, 0.0) != RQ_OK) return RQ_NOT_POSITIVE_DEFINITE;
    double a2 = 0.0;
    if (actT) {
      memset(s->e2, 0, NW * sizeof(double));
      memset(s->z2, 0, NDYN * sizeof(double));
      for (int r = 0; r < NX; ++r) s->e2[(NH - 1) * NZ + NM + r] = s->aT[r];
      rq_solve(s, s->e2, s->z2, s->dd2, s->dnu2);
      for (int r = 0; r < NX; ++r) a2 += s->aT[r] * s->dd2[(NH - 1) * NZ + NM + r];
      if (!(fabs(a2) > 0.0)) return RQ_TERMINAL_ROW_SINGULAR;
    }
    double tT = 0.0;
    int met = 0;
    for (int it = 0; it < ACT_MAX_ITER && !met; ++it) {
      for (int i = 0; i < NW; ++i)
        s->rho[i] = s->gf[i] + (act[i] ? lam[i] - W * target[i] : 0.0);
      rq_solve(s, s->rho, re0, dd, dnu);
      if (actT) {
        double a1 = 0.0;
        for (int r = 0; r < NX; ++r) a1 += s->aT[r] * dd[(NH - 1) * NZ + NM + r];
        tT = (bT - a1) / a2; /* aT'dx(N) = bT with dd = dd1 + tT dd2 */
        for (int i = 0; i < NW; ++i) dd[i] += tT * s->dd2[i];
        for (int i = 0; i < NDYN; ++i) dnu[i] += tT * s->dnu2[i];
      }
      double err = 0.0;
      for (int i = 0; i < NW; ++i)
        if (act[i]) {
          double r = dd[i] - target[i];
          err = RQ_MAX(err, fabs(r));
          lam[i] += W * r;
        }
      met = err <= ACT_TOL * sc_s;
    }
    if (!met) return RQ_BOUNDS_NOT_MET;
    /* a held bound whose multiplier has the wrong sign is released, a left-out bound the
       answer violates is held (its multiplier from 0), and the QP solved again: an
       active-set change of a few bounds at once, as the previous QP's answer at a
       degenerate bound (a multiplier of ~0) may need; an interior point method leaves
       such a bound ~sqrt(mu) off and its SQP cannot meet complementarity there */
    int changed = 0;
    for (int i = 0; i < NW; ++i) {
      s->d[i] = act[i] ? target[i] : dd[i];
      if ((act[i] > 0 && !(lam[i] >= 0.0)) || (act[i] < 0 && !(lam[i] <= 0.0))) {
        act[i] = 0;
        lam[i] = 0.0;
        changed = 1;
      } else if (!act[i] && HAS_LB[i] && !(s->d[i] >= s->lbd[i])) {
        act[i] = -1;
        changed = 1;
      } else if (!act[i] && HAS_UB[i] && !(s->d[i] <= s->ubd[i])) {
        act[i] = 1;
        changed = 1;
      }
    }
    if (actT && !(tT >= 0.0)) {
      actT = 0;
      changed = 1;
    } else if (!actT) {
      double adx = 0.0;
      for (int r = 0; r < NX; ++r) adx += s->aT[r] * s->d[(NH - 1) * NZ + NM + r];
      if (!(adx <= bT)) {
        actT = 1;
        changed = 1;
      }
    }
    if (changed) continue;
    for (int i = 0; i < NW; ++i) {
      s->tu[i] = act[i] > 0 ? lam[i] : 0.0;
      s->tl[i] = act[i] < 0 ? -lam[i] : 0.0;
    }
    memcpy(s->nu, dnu, NDYN * sizeof(double));
    rq_residuals(s, tT);
    const double rd_max = rq_amax(s->rd, NW), re_max = rq_amax(s->re, NDYN);
    if (!(rd_max <= IPM_LOOSE * IPM_TOL_RES * sc_d && re_max <= IPM_LOOSE * IPM_TOL_RES * sc_e))
      return RQ_RESIDUAL_TOO_LARGE;
    *tT_out = tT;
    return RQ_OK;
  }
  return RQ_ACTIVE_SET_CYCLING; /* the active set still changing after ACT_ROUNDS rounds */
}

/* The QP at the current iterate (data in s): min 1/2 d'Hd + gf'd, linearised dynamics,
 * lbd <= d <= ubd, aT'dx(N) <= bT. Returns RQ_OK (converged: s->d, s->nu, tl, tu, *tT) or the reason it did not
 * (RQ_NOT_FINITE, RQ_NOT_POSITIVE_DEFINITE, RQ_ITERATION_LIMIT). */
static int rq_qp(rq_ws *s, double bT, double *tT_out, int *iters) {
  double sT, tT, dsT = 0.0, dtT = 0.0;
  int ncomp = 1;
  for (int i = 0; i < NW; ++i) ncomp += HAS_LB[i] + HAS_UB[i];
  /* start: d = 0, the multipliers from the SQP iterate's (a bound's own side), slacks
     and multipliers at least IPM_S0 / IPM_T0 into the interior: 7.0 interior point
     iterations per QP on the quadruple tank's warm solves, 8.3 from s = t = 1 */
  memset(s->d, 0, NW * sizeof(double));
  memcpy(s->nu, s->lg, NDYN * sizeof(double));
  for (int i = 0; i < NW; ++i) {
    s->sl[i] = HAS_LB[i] ? RQ_MAX(-s->lbd[i], IPM_S0) : 1.0;
    s->su[i] = HAS_UB[i] ? RQ_MAX(s->ubd[i], IPM_S0) : 1.0;
    s->tl[i] = HAS_LB[i] ? RQ_MAX(-s->lw[i], IPM_T0) : 0.0;
    s->tu[i] = HAS_UB[i] ? RQ_MAX(s->lw[i], IPM_T0) : 0.0;
  }
  sT = RQ_MAX(bT, IPM_S0);
  tT = RQ_MAX(s->lg[NDYN], IPM_T0);
  double sc_d, sc_s, sc_e; /* residual tests relative to the data's magnitude */
  rq_scales(s, &sc_d, &sc_s, &sc_e);
  const double tol_d = IPM_TOL_RES * sc_d, tol_s = IPM_TOL_RES * sc_s, tol_e = IPM_TOL_RES * sc_e;
  for (int it = 0; it < IPM_MAX_ITER; ++it) {
    rq_residuals(s, tT);
    double mu = sT * tT;
    for (int i = 0; i < NW; ++i) mu += s->sl[i] * s->tl[i] + s->su[i] * s->tu[i];
    mu /= ncomp;
    /* r_s: sl - d + lbd, su + d - ubd, sT + aT'dx(N) - bT */
    double rs_max = 0.0;
    for (int i = 0; i < NW; ++i) {
      s->asl[i] = HAS_LB[i] ? s->sl[i] - s->d[i] + s->lbd[i] : 0.0;
      s->asu[i] = HAS_UB[i] ? s->su[i] + s->d[i] - s->ubd[i] : 0.0;
      rs_max = RQ_MAX(rs_max, RQ_MAX(fabs(s->asl[i]), fabs(s->asu[i])));
    }
    double adx = 0.0;
    for (int r = 0; r < NX; ++r) adx += s->aT[r] * s->d[(NH - 1) * NZ + NM + r];
    double rsT = sT + adx - bT;
    rs_max = RQ_MAX(rs_max, fabs(rsT));
    double rd_max = rq_amax(s->rd, NW), re_max = rq_amax(s->re, NDYN);
    *iters = it;
    if (!isfinite(rd_max + re_max + rs_max + mu)) return RQ_NOT_FINITE;
    if (rd_max <= tol_d && re_max <= tol_e && rs_max <= tol_s && mu <= IPM_TOL_MU) {
      *tT_out = tT;
      return RQ_OK;
    }
    if (it + 1 == IPM_MAX_ITER) {
      /* the last iteration: its iterate is the answer where it is nearly converged (the
         SQP's test on the NLP decides convergence, the QP only proposes the step) */
      if (rd_max <= IPM_LOOSE * tol_d && re_max <= IPM_LOOSE * tol_e &&
          rs_max <= IPM_LOOSE * tol_s && mu <= IPM_TOL_MU_LOOSE) {
        *tT_out = tT;
        return RQ_OK;
      }
      break;
    }
    /* the barrier's diagonal */
    for (int i = 0; i < NW; ++i)
      s->Dg[i] = (HAS_LB[i] ? s->tl[i] / s->sl[i] : 0.0) + (HAS_UB[i] ? s->tu[i] / s->su[i] : 0.0);
    double reg = 0.0;
    int fact = rq_factor(s, reg);
    for (int tries = 0; fact != RQ_OK && tries < 17; ++tries) {
      reg = reg == 0.0 ? 1e-8 : reg * 10.0;
      fact = rq_factor(s, reg);
    }
    if (fact != RQ_OK) {
      /* the barrier's terms have outgrown double precision: the iterate is the answer
         where it already meets the residual test and a looser complementarity */
      if (rd_max <= IPM_LOOSE * tol_d && re_max <= IPM_LOOSE * tol_e &&
          rs_max <= IPM_LOOSE * tol_s && mu <= IPM_TOL_MU_LOOSE) {
        *tT_out = tT;
        return RQ_OK;
      }
      return RQ_NOT_POSITIVE_DEFINITE;
    }
    /* predictor (sigma = 0), then corrector; the residuals r_s are kept in asl/asu */
    /* The terminal row is kept out of the factorisation (its barrier term wT a a' grows
       to 1e20 and more, and added to P(N) it would erase P(N)'s other entries in double
       precision): its multiplier step is one scalar, found by a Schur complement from the
       response (dd2, dnu2) of the system to a unit multiplier. */
    memset(s->e2, 0, NW * sizeof(double));
    memset(s->z2, 0, NDYN * sizeof(double));
    for (int r = 0; r < NX; ++r) s->e2[(NH - 1) * NZ + NM + r] = s->aT[r];
    rq_solve(s, s->e2, s->z2, s->dd2, s->dnu2);
    double a2 = 0.0;
    for (int r = 0; r < NX; ++r) a2 += s->aT[r] * s->dd2[(NH - 1) * NZ + NM + r];
    double sigma_mu = 0.0;
    for (int pass = 0; pass < 2; ++pass) {
      /* rho = r_d + [(-rc_u + tu r_su)/su - (-rc_l + tl r_sl)/sl] + aT (-rc_T + tT r_sT)/sT
         with rc = s t (+ ds_aff dt_aff - sigma mu on the corrector pass) */
      for (int i = 0; i < NW; ++i) {
        double v = s->rd[i];
        if (HAS_UB[i]) {
          double rc = s->su[i] * s->tu[i];
          if (pass) rc += s->dsu[i] * s->dtu[i] - sigma_mu;
          v += (-rc + s->tu[i] * s->asu[i]) / s->su[i];
        }
        if (HAS_LB[i]) {
          double rc = s->sl[i] * s->tl[i];
          if (pass) rc += s->dsl[i] * s->dtl[i] - sigma_mu;
          v -= (-rc + s->tl[i] * s->asl[i]) / s->sl[i];
        }
        s->rho[i] = v;
      }
      double rcT = sT * tT;
      if (pass) rcT += dsT * dtT - sigma_mu;
      /* dtT = eT + (tT / sT) a'dx(N), with dd = dd1 + dtT dd2 (the two responses) */
      rq_solve(s, s->rho, s->re, s->dd, s->dnu);
      double a1 = 0.0;
      for (int r = 0; r < NX; ++r) a1 += s->aT[r] * s->dd[(NH - 1) * NZ + NM + r];
      double eTw = (-rcT + tT * rsT) / tT; /* eT sT / tT */
      double dtTn = (-eTw - a1) / (a2 - sT / tT);
      for (int i = 0; i < NW; ++i) s->dd[i] += dtTn * s->dd2[i];
      for (int i = 0; i < NDYN; ++i) s->dnu[i] += dtTn * s->dnu2[i];
      /* rq_solve minimises 1/2 dd'H dd + rho'dd with dd(k+1) = A dd(k) + B du - re */
      double adxd = 0.0;
      for (int r = 0; r < NX; ++r) adxd += s->aT[r] * s->dd[(NH - 1) * NZ + NM + r];
      for (int i = 0; i < NW; ++i) {
        if (HAS_LB[i]) {
          double rc = s->sl[i] * s->tl[i];
          if (pass) rc += s->dsl[i] * s->dtl[i] - sigma_mu;
          double ds = s->dd[i] - s->asl[i];
          s->atl[i] = (-rc - s->tl[i] * ds) / s->sl[i];
          s->tmp2[i] = ds;
        } else {
          s->atl[i] = 0.0;
          s->tmp2[i] = 0.0;
        }
        if (HAS_UB[i]) {
          double rc = s->su[i] * s->tu[i];
          if (pass) rc += s->dsu[i] * s->dtu[i] - sigma_mu;
          double ds = -s->dd[i] - s->asu[i];
          s->atu[i] = (-rc - s->tu[i] * ds) / s->su[i];
          s->tmp2[NW + i] = ds;
        } else {
          s->atu[i] = 0.0;
          s->tmp2[NW + i] = 0.0;
        }
      }
      double nsT = -adxd - rsT;
      double ntT = dtTn;
      /* step to the boundary */
      double a = 1.0;
      a = rq_step(s->sl, s->tmp2, HAS_LB, NW, a);
      a = rq_step(s->su, s->tmp2 + NW, HAS_UB, NW, a);
      a = rq_step(s->tl, s->atl, HAS_LB, NW, a);
      a = rq_step(s->tu, s->atu, HAS_UB, NW, a);
      if (nsT < 0.0) a = RQ_MIN(a, -sT / nsT);
      if (ntT < 0.0) a = RQ_MIN(a, -tT / ntT);
      if (!pass) {
        /* predictor: keep its slack and multiplier steps for the corrector */
        double mu_aff = (sT + a * nsT) * (tT + a * ntT);
        for (int i = 0; i < NW; ++i) {
          if (HAS_LB[i]) mu_aff += (s->sl[i] + a * s->tmp2[i]) * (s->tl[i] + a * s->atl[i]);
          if (HAS_UB[i])
            mu_aff += (s->su[i] + a * s->tmp2[NW + i]) * (s->tu[i] + a * s->atu[i]);
        }
        mu_aff /= ncomp;
        double ratio = mu_aff / mu;
        sigma_mu = ratio * ratio * ratio * mu;
        for (int i = 0; i < NW; ++i) {
          s->dsl[i] = s->tmp2[i];
          s->dsu[i] = s->tmp2[NW + i];
          s->dtl[i] = s->atl[i];
          s->dtu[i] = s->atu[i];
        }
        dsT = nsT;
        dtT = ntT;
        continue;
      }
      a = RQ_MIN(1.0, IPM_TAU * a);
      for (int i = 0; i < NW; ++i) {
        s->d[i] += a * s->dd[i];
        if (HAS_LB[i]) {
          s->sl[i] += a * s->tmp2[i];
          s->tl[i] += a * s->atl[i];
        }
        if (HAS_UB[i]) {
          s->su[i] += a * s->tmp2[NW + i];
          s->tu[i] += a * s->atu[i];
        }
      }
      for (int i = 0; i < NDYN; ++i) s->nu[i] += a * s->dnu[i];
      sT += a * nsT;
      tT += a * ntT;
    }
  }
  *iters = IPM_MAX_ITER;
  return RQ_ITERATION_LIMIT;
}

/* Evaluate the NLP at w (stage data, constraints g, objective gradient) and its test. */
static int rq_eval(rq_ws *s, const double *w, const double *p, const double *lam_w,
                   const double *lam_g, double *g, double *obj, double *pr, double *du,
                   casadi_int *iw) {
  double F = 0.0;
  *pr = 0.0;
  for (int k = 0; k < NH; ++k) {
    const double *x = rq_x(w, p, k), *u = rq_u(w, k);
    double *H = s->H + k * NZ * NZ;
    if (rq_stage(x, u, lam_g + k * NX, s->f + k * NX, s->A + k * NX * NX,
                 s->B + k * NX * NM, H, iw, s->nested))
      return RQ_EVAL_FAILED;
    for (int r = 0; r < NX; ++r)
      for (int c = 0; c < NX; ++c) H[r + c * NZ] += Q2[r * NX + c];
    for (int r = 0; r < NM; ++r)
      for (int c = 0; c < NM; ++c) H[(NX + r) + (NX + c) * NZ] += R2[r * NM + c];
    F += rq_quad(QW, x, NX) + rq_quad(RW, u, NM);
    const double *xn = rq_x(w, p, k + 1);
    for (int r = 0; r < NX; ++r) {
      s->c[k * NX + r] = s->f[k * NX + r] - xn[r];
      g[k * NX + r] = xn[r] - s->f[k * NX + r];
      *pr = RQ_MAX(*pr, fabs(g[k * NX + r]));
    }
    /* objective gradient */
    double tq[NX > NM ? NX : NM];
    rq_mv(R2, u, tq, NM);
    for (int r = 0; r < NM; ++r) s->gf[k * NZ + r] = tq[r];
    if (k + 1 < NH) {
      rq_mv(Q2, xn, tq, NX);
      for (int r = 0; r < NX; ++r) s->gf[k * NZ + NM + r] = tq[r];
    }
  }
  const double *xN = rq_x(w, p, NH);
  double T = rq_quad(PW, xN, NX);
  F += T;
  g[NDYN] = T;
  *pr = RQ_MAX(*pr, T - ALPHA);
  rq_mv(P2, xN, s->aT, NX); /* the terminal row's gradient: 2 P_s x(N) */
  /* the terminal block of the Lagrangian's Hessian: (1 + mu) 2 P_s */
#if GAUSS_NEWTON
  /* the convex variant (the quick feasibility test's): the terminal row's curvature only
     where its multiplier is positive, as solvers.nlp.convex_hessian */
  for (int i = 0; i < NX * NX; ++i) s->HN[i] = (1.0 + RQ_MAX(lam_g[NDYN], 0.0)) * P2[i];
#else
  for (int i = 0; i < NX * NX; ++i) s->HN[i] = (1.0 + lam_g[NDYN]) * P2[i];
#endif
  for (int r = 0; r < NX; ++r) s->gf[(NH - 1) * NZ + NM + r] = s->aT[r];
  for (int i = 0; i < NW; ++i) *pr = RQ_MAX(*pr, RQ_MAX(LBW[i] - w[i], w[i] - UBW[i]));
  if (*pr < 0.0) *pr = 0.0;
  /* the Lagrangian's gradient */
  double dmax = 0.0, mu = lam_g[NDYN];
  for (int k = 0; k < NH; ++k) {
    const double *B = s->B + k * NX * NM;
    const double *nu = lam_g + k * NX;
    for (int r = 0; r < NM; ++r) {
      double v = s->gf[k * NZ + r] + lam_w[k * NZ + r];
      for (int i = 0; i < NX; ++i) v -= B[i + r * NX] * nu[i];
      dmax = RQ_MAX(dmax, fabs(v));
    }
    for (int r = 0; r < NX; ++r) {
      int i0 = k * NZ + NM + r;
      double v = s->gf[i0] + lam_w[i0] + nu[r];
      if (k + 1 < NH) {
        const double *An = s->A + (k + 1) * NX * NX;
        for (int i = 0; i < NX; ++i) v -= An[i + r * NX] * lam_g[(k + 1) * NX + i];
      } else {
        v += mu * s->aT[r];
      }
      dmax = RQ_MAX(dmax, fabs(v));
    }
  }
  *du = dmax;
  *obj = F;
  for (int i = 0; i < NG; ++i)
    if (!isfinite(g[i])) return RQ_NOT_FINITE;
  return isfinite(F) && isfinite(dmax) ? RQ_OK : RQ_NOT_FINITE;
}

/* Complementarity at an iterate: every bound (and the terminal row) is either met with
   equality to within COMP_TOL or has a multiplier of at most COMP_TOL of the right sign. */
static int rq_complementary(const double *w, const double *lam_w, double T, double mu) {
  for (int i = 0; i < NW; ++i) {
    double l = lam_w[i];
    if (l > 0.0 && !(l <= COMP_TOL || UBW[i] - w[i] <= COMP_TOL)) return 0;
    if (l < 0.0 && !(-l <= COMP_TOL || w[i] - LBW[i] <= COMP_TOL)) return 0;
  }
  if (mu > COMP_TOL && ALPHA - T > COMP_TOL) return 0;
  if (mu < -COMP_TOL) return 0;
  return 1;
}

static double rq_l1_infeas(const double *w, const double *g) {
  double v = 0.0;
  for (int i = 0; i < NDYN; ++i) v += fabs(g[i]);
  v += RQ_MAX(g[NDYN] - ALPHA, 0.0);
  for (int i = 0; i < NW; ++i) v += RQ_MAX(LBW[i] - w[i], 0.0) + RQ_MAX(w[i] - UBW[i], 0.0);
  return v;
}

/* Objective and constraints only (a line-search trial). */
static int rq_trial(rq_ws *s, const double *w, const double *p, double *g, double *obj,
                    casadi_int *iw) {
  double F = 0.0;
  for (int k = 0; k < NH; ++k) {
    const double *x = rq_x(w, p, k), *u = rq_u(w, k);
    if (rq_map(x, u, s->ft + k * NX, iw, s->nested)) return RQ_EVAL_FAILED;
    F += rq_quad(QW, x, NX) + rq_quad(RW, u, NM);
    const double *xn = rq_x(w, p, k + 1);
    for (int r = 0; r < NX; ++r) g[k * NX + r] = xn[r] - s->ft[k * NX + r];
  }
  double T = rq_quad(PW, rq_x(w, p, NH), NX);
  g[NDYN] = T;
  *obj = F + T;
  for (int i = 0; i < NDYN + 1; ++i)
    if (!isfinite(g[i])) return RQ_NOT_FINITE;
  return isfinite(*obj) ? RQ_OK : RQ_NOT_FINITE;
}


static int satmpc_riccati_body(const casadi_real **arg, casadi_real **res, casadi_int *iw,
                               casadi_real *work) {
  rq_ws S, *s = &S;
  rq_carve(s, work);
  const double *p = arg[1];
  double g[NG], gt[NG], obj = 0.0, pr = 0.0, du = 0.0, sigma = 0.0;
  for (int i = 0; i < NW; ++i) s->wc[i] = arg[0] ? arg[0][i] : 0.0;
  for (int i = 0; i < NW; ++i) s->lw[i] = arg[2] ? arg[2][i] : 0.0;
  for (int i = 0; i < NG; ++i) s->lg[i] = arg[3] ? arg[3][i] : 0.0;
  int ok = 0, failed = 0, qp_iters = 0, rejected = 0;
  for (int it = 0; it <= MAX_ITER; ++it) {
    if (rq_eval(s, s->wc, p, s->lw, s->lg, g, &obj, &pr, &du, iw) != RQ_OK) {
      failed = 1;
      break;
    }
    if (pr < TOL_PR && du < TOL_DU && rq_complementary(s->wc, s->lw, g[NDYN], s->lg[NDYN])) {
      ok = 1;
      break;
    }
    if (it == MAX_ITER) break;
    for (int i = 0; i < NW; ++i) {
      s->lbd[i] = LBW[i] - s->wc[i];
      s->ubd[i] = UBW[i] - s->wc[i];
    }
    double tT = 0.0;
    if (rq_qp_active(s, ALPHA - g[NDYN], &tT) == RQ_OK) {
      __atomic_fetch_add(&rq_count_active, 1, __ATOMIC_RELAXED);
    } else {
      __atomic_fetch_add(&rq_count_interior, 1, __ATOMIC_RELAXED);
      if (rq_qp(s, ALPHA - g[NDYN], &tT, &qp_iters) != RQ_OK) break;
    }
    /* penalty and merit (sqpmethod's l1 merit) */
    double lmax = fabs(tT);
    for (int i = 0; i < NW; ++i) lmax = RQ_MAX(lmax, fabs(s->tu[i] - s->tl[i]));
    for (int i = 0; i < NDYN; ++i) lmax = RQ_MAX(lmax, fabs(s->nu[i]));
    sigma = RQ_MAX(sigma, 1.01 * lmax);
    double infeas = rq_l1_infeas(s->wc, g);
    double merit = obj + sigma * infeas;
    double dirder = -sigma * infeas;
    for (int i = 0; i < NW; ++i) dirder += s->gf[i] * s->d[i];
    double t = 1.0;
    int accepted = 0;
    for (int ls = 0; ls < MAX_ITER_LS; ++ls) {
      for (int i = 0; i < NW; ++i) s->wt[i] = s->wc[i] + t * s->d[i];
      double ot = 0.0;
      if (rq_trial(s, s->wt, p, gt, &ot, iw) == RQ_OK &&
          ot + sigma * rq_l1_infeas(s->wt, gt) <= merit + 1e-4 * t * dirder) {
        accepted = 1;
        break;
      }
      if (ls + 1 < MAX_ITER_LS) t *= 0.8; /* sqpmethod's: 3 trials of 0.8, then the step anyway */
    }
    /* Steps the merit function rejects, three times in a row: an interior point QP of an
       indefinite Hessian has led the SQP away from the warm start's KKT point (seen on the
       cart-pendulum: cycling between far steps for all MAX_ITER iterations). Such a solve
       is left to the multiple-shooting solver (active-set QPs, from the same start). */
    rejected = accepted ? 0 : rejected + 1;
    if (rejected >= MAX_REJECTED) break;
    for (int i = 0; i < NW; ++i) {
      s->wc[i] += t * s->d[i];
      s->lw[i] += t * ((s->tu[i] - s->tl[i]) - s->lw[i]);
    }
    for (int i = 0; i < NDYN; ++i) s->lg[i] += t * (s->nu[i] - s->lg[i]);
    s->lg[NDYN] += t * (tT - s->lg[NDYN]);
  }
  if (failed) {
    pr = INFINITY;
    du = INFINITY;
  } else if (!ok && pr < TOL_PR && du < TOL_DU) {
    du = INFINITY; /* passes sqpmethod's test but not complementarity: not converged */
  }
  if (res[0]) memcpy(res[0], s->wc, NW * sizeof(double));
  if (res[1]) memcpy(res[1], g, NG * sizeof(double));
  if (res[2]) memcpy(res[2], s->lw, NW * sizeof(double));
  if (res[3]) memcpy(res[3], s->lg, NG * sizeof(double));
  if (res[4]) {
    res[4][0] = pr;
    res[4][1] = du;
  }
  return 0;
}

/* CasADi's calling convention (what casadi.external and the C loop look up). */
static const casadi_int rq_sp_w[3] = {NW, 1, 1};
static const casadi_int rq_sp_p[3] = {NX, 1, 1};
static const casadi_int rq_sp_g[3] = {NG, 1, 1};
static const casadi_int rq_sp_k[3] = {2, 1, 1};

CASADI_SYMBOL_EXPORT int satmpc_riccati(const casadi_real **arg, casadi_real **res,
                                        casadi_int *iw, casadi_real *w, int mem) {
  (void)mem;
  return satmpc_riccati_body(arg, res, iw, w);
}
CASADI_SYMBOL_EXPORT int satmpc_riccati_checkout(void) { return 0; }
CASADI_SYMBOL_EXPORT void satmpc_riccati_release(int mem) { (void)mem; }
CASADI_SYMBOL_EXPORT void satmpc_riccati_incref(void) {}
CASADI_SYMBOL_EXPORT void satmpc_riccati_decref(void) {}
CASADI_SYMBOL_EXPORT casadi_int satmpc_riccati_n_in(void) { return 4; }
CASADI_SYMBOL_EXPORT casadi_int satmpc_riccati_n_out(void) { return 5; }
CASADI_SYMBOL_EXPORT const char *satmpc_riccati_name_in(casadi_int i) {
  static const char *names[] = {"w0", "p", "lam_w0", "lam_g0"};
  return i >= 0 && i < 4 ? names[i] : 0;
}
CASADI_SYMBOL_EXPORT const char *satmpc_riccati_name_out(casadi_int i) {
  static const char *names[] = {"w", "g", "lam_w", "lam_g", "kkt"};
  return i >= 0 && i < 5 ? names[i] : 0;
}
CASADI_SYMBOL_EXPORT const casadi_int *satmpc_riccati_sparsity_in(casadi_int i) {
  switch (i) {
    case 0: return rq_sp_w;
    case 1: return rq_sp_p;
    case 2: return rq_sp_w;
    case 3: return rq_sp_g;
    default: return 0;
  }
}
CASADI_SYMBOL_EXPORT const casadi_int *satmpc_riccati_sparsity_out(casadi_int i) {
  switch (i) {
    case 0: return rq_sp_w;
    case 1: return rq_sp_g;
    case 2: return rq_sp_w;
    case 3: return rq_sp_g;
    case 4: return rq_sp_k;
    default: return 0;
  }
}
CASADI_SYMBOL_EXPORT int satmpc_riccati_work(casadi_int *sz_arg, casadi_int *sz_res,
                                             casadi_int *sz_iw, casadi_int *sz_w) {
  if (sz_arg) *sz_arg = 4;
  if (sz_res) *sz_res = 5;
  if (sz_iw) *sz_iw = NESTED_IW;
  if (sz_w) *sz_w = WS_DOUBLES + NESTED_W;
  return 0;
}
