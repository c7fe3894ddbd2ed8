/* satmpc-bench's closed loop of one trajectory in C (see compiled_loop.py). What it
 * needs before it (CasADi's generated code for the model's map, the buffers' index
 * macros), what it provides and its return codes: compiled_loop.h. */
#include "compiled_loop.h"
#include <math.h>
#include <string.h>
#include <time.h>

/* satmpc-bench: the closed loop of one trajectory (see compiled_loop.py). */
#define IV(name) iv[I_##name]
#define PTR(type, name) ((type)p[P_##name])
/* The compiled solver (a function of the solver's own library, passed by address). */
typedef int (*satmpc_solver_t)(const casadi_real **, casadi_real **, casadi_int *,
                               casadi_real *, int);

static double satmpc_now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* x+ = f(x, u) (n states), the model's map as generated C. A failed evaluation (the
 * map's flag: generated code of a pure expression has none to give, but its contract
 * allows one) gives a state of NaNs, which the callers' finiteness tests then meet, as
 * the Python loop meets a failed CasADi call. */
static void satmpc_step(void **p, long long n, const double *x, const double *u, double *out) {
  const casadi_real **arg = PTR(const casadi_real **, darg);
  casadi_real **res = PTR(casadi_real **, dres);
  arg[0] = x;
  arg[1] = u;
  res[0] = out;
  if (satmpc_dyn(arg, res, PTR(casadi_int *, diw), PTR(casadi_real *, dwork), 0) != 0)
    for (long long i = 0; i < n; i++) out[i] = NAN;
}

/* (v @ A) @ v, summed in the order NumPy's matmul writes it. */
static double satmpc_quad(const double *A, const double *v, long long n) {
  double s = 0.0;
  for (long long c = 0; c < n; c++) {
    double t = 0.0;
    for (long long r = 0; r < n; r++) t += v[r] * A[r * n + c];
    s += t * v[c];
  }
  return s;
}

/* The decision vector one step later (Layout.shift), from src into dst. */
static void satmpc_shift_w(void **p, long long *iv, const double *src, double *dst) {
  long long n = IV(n), b = IV(n) + IV(m), nw = IV(nw);
  memcpy(dst, src + b, (size_t)(nw - b) * sizeof(double));
  memcpy(dst + nw - b, src + nw - b, (size_t)(b - n) * sizeof(double));
  satmpc_step(p, n, src + nw - n, src + nw - b, dst + nw - n);
}

/* The multipliers one step later (Layout.shift_duals). */
static void satmpc_shift_duals(long long *iv, const double *lw, const double *lg,
                               double *dw, double *dg) {
  long long n = IV(n), b = IV(n) + IV(m), nw = IV(nw), ng = IV(ng);
  memcpy(dw, lw + b, (size_t)(nw - b) * sizeof(double));
  memcpy(dw + nw - b, lw + nw - b, (size_t)b * sizeof(double));
  memcpy(dg, lg + n, (size_t)(ng - 1 - n) * sizeof(double));
  memcpy(dg + ng - 1 - n, lg + ng - 1 - n, (size_t)(n + 1) * sizeof(double));
}

/* policies.saturation(...).run: leading inputs at the bound u(0) is at (0: none). */
static long long satmpc_run(void **p, long long *iv, double tol) {
  long long N = IV(horizon), m = IV(m), run = N;
  const double *U = PTR(const double *, plan_u);
  const double *lo = PTR(const double *, u_min), *hi = PTR(const double *, u_max);
  for (long long i = 0; i < m; i++) {
    int at_lo = fabs(U[i] - lo[i]) <= tol, at_hi = fabs(U[i] - hi[i]) <= tol;
    if (!at_lo && !at_hi) return 0;
    long long r = N;
    for (long long k = 0; k < N; k++) {
      double v = U[k * m + i];
      int same = at_lo ? fabs(v - lo[i]) <= tol : fabs(v - hi[i]) <= tol;
      if (!same) { r = k; break; }
    }
    if (r < run) run = r;
  }
  return run;
}

/* How many predicted inputs to apply (Policy.plan of classic, reuse, periodic). */
static long long satmpc_plan(void **p, long long *iv, double *dv) {
  if (IV(kind) == 2) return IV(every) < IV(horizon) ? IV(every) : IV(horizon);
  if (IV(kind) != 1) return 1;
  if (!IV(reuse_every) && IV(n_nlp) != 1) return 1;
  long long run = satmpc_run(p, iv, dv[D_sat_tol]);
  if (run < (IV(min_run) > 2 ? IV(min_run) : 2)) return 1;
  if (IV(max_reuse) >= 0 && 1 + IV(max_reuse) < run) return 1 + IV(max_reuse);
  return run;
}

static int satmpc_finite(const double *v, long long n) {
  for (long long i = 0; i < n; i++)
    if (!isfinite(v[i])) return 0;
  return 1;
}

/* Run the loop from the state in iv/dv/p until it ends (DONE, status set) or a solve
   did not converge (FALLBACK: Python solves, stores the answer, sets pending, calls
   again). */
CASADI_SYMBOL_EXPORT int satmpc_loop(long long *iv, double *dv, void **p) {
  long long n = IV(n), m = IV(m), N = IV(horizon), nw = IV(nw), ng = IV(ng);
  long long b = n + m;
  double *x = PTR(double *, x), *wp = PTR(double *, wp);
  double *lwp = PTR(double *, lwp), *lgp = PTR(double *, lgp);
  double *plan_u = PTR(double *, plan_u), *secs = PTR(double *, secs);
  double *xs = PTR(double *, xs), *us = PTR(double *, us), *uc = PTR(double *, uc);
  double *w0 = PTR(double *, w0), *lw0 = PTR(double *, lw0), *lg0 = PTR(double *, lg0);
  double *xn = PTR(double *, xn);
  signed char *flags = PTR(signed char *, flags);
  const double *x_lo = PTR(const double *, x_lo), *x_hi = PTR(const double *, x_hi);
  const double *u_min = PTR(const double *, u_min), *u_max = PTR(const double *, u_max);
  const double *dist = PTR(const double *, dist);
  for (;;) {
    int solved = 0;
    const double *u;
    if (IV(pending)) {
      IV(pending) = 0;
      goto have_solution;
    }
    for (long long i = 0; i < n; i++)
      if (x[i] < x_lo[i] || x[i] > x_hi[i]) { IV(status) = 1; return DONE; }
    if (!satmpc_finite(x, n)) { IV(status) = 2; return DONE; }
    if (satmpc_quad(PTR(const double *, P), x, n) <= dv[D_alpha]) { IV(status) = 0; return DONE; }
    if (IV(k) >= IV(max_steps)) { IV(status) = 3; return DONE; }
    if (IV(j) < IV(plan_len)) {
      u = plan_u + IV(j) * m;
      IV(j) += 1;
      /* keep the warm start aligned with the open-loop plan being applied */
      satmpc_shift_w(p, iv, wp, w0);
      memcpy(wp, w0, (size_t)nw * sizeof(double));
      if (IV(have_lam)) {
        satmpc_shift_duals(iv, lwp, lgp, lw0, lg0);
        memcpy(lwp, lw0, (size_t)nw * sizeof(double));
        memcpy(lgp, lg0, (size_t)ng * sizeof(double));
      }
    } else {
      if (IV(k) == 0 && IV(first_avail)) {
        memcpy(wp, PTR(const double *, first_w), (size_t)nw * sizeof(double));
        IV(have_lam) = IV(first_lam);
        if (IV(first_lam)) {
          memcpy(lwp, PTR(const double *, first_lw), (size_t)nw * sizeof(double));
          memcpy(lgp, PTR(const double *, first_lg), (size_t)ng * sizeof(double));
        }
        secs[IV(n_nlp)] = dv[D_first_seconds];
        IV(n_nlp) += 1;
      } else {
        satmpc_shift_w(p, iv, wp, w0);
        if (IV(have_lam)) {
          satmpc_shift_duals(iv, lwp, lgp, lw0, lg0);
        } else {
          memset(lw0, 0, (size_t)nw * sizeof(double));
          memset(lg0, 0, (size_t)ng * sizeof(double));
        }
        memcpy(PTR(double *, par), x, (size_t)n * sizeof(double));
        const casadi_real **arg = PTR(const casadi_real **, arg);
        casadi_real **res = PTR(casadi_real **, res);
        arg[0] = w0;
        arg[1] = PTR(double *, par);
        arg[2] = lw0;
        arg[3] = lg0;
        res[0] = PTR(double *, wout);
        res[1] = PTR(double *, gout);
        res[2] = PTR(double *, lwout);
        res[3] = PTR(double *, lgout);
        res[4] = PTR(double *, kkt);
        double t0 = satmpc_now();
        satmpc_solver_t solve = (satmpc_solver_t)p[P_solver];
        /* A solver that returns non-zero (an evaluation failed) may leave its outputs
           half written: that solve is not converged, whatever its kkt cells hold. */
        int flag = solve(arg, res, PTR(casadi_int *, iw), PTR(casadi_real *, work), (int)IV(mem));
        secs[IV(n_nlp)] = satmpc_now() - t0;
        const double *kkt = PTR(const double *, kkt);
        int ok = flag == 0 && kkt[0] < dv[D_tol_pr] && kkt[1] < dv[D_tol_du];
        ok = ok && satmpc_finite(res[0], nw) && satmpc_finite(res[1], ng);
        if (!ok) return FALLBACK; /* secs[n_nlp] holds this attempt's time */
        memcpy(wp, res[0], (size_t)nw * sizeof(double));
        memcpy(lwp, res[2], (size_t)nw * sizeof(double));
        memcpy(lgp, res[3], (size_t)ng * sizeof(double));
        IV(have_lam) = 1;
        IV(n_nlp) += 1;
      }
    have_solution:
      for (long long k = 0; k < N; k++)
        for (long long i = 0; i < m; i++) plan_u[k * m + i] = wp[k * b + i];
      u = plan_u;
      IV(j) = 1;
      IV(plan_len) = satmpc_plan(p, iv, dv);
      solved = 1;
    }
    for (long long i = 0; i < m; i++) {
      double v = u[i] > u_min[i] ? u[i] : u_min[i];
      uc[i] = v < u_max[i] ? v : u_max[i];
    }
    dv[D_cost] += satmpc_quad(PTR(const double *, Q), x, n) +
                  satmpc_quad(PTR(const double *, R), uc, m);
    satmpc_step(p, n, x, uc, xn);
    long long k = IV(k);
    if (IV(has_dist))
      for (long long i = 0; i < n; i++) xn[i] = xn[i] + dist[k * n + i];
    memcpy(us + k * m, uc, (size_t)m * sizeof(double));
    memcpy(xs + (k + 1) * n, xn, (size_t)n * sizeof(double));
    memcpy(x, xn, (size_t)n * sizeof(double));
    flags[k] = (signed char)solved;
    IV(k) = k + 1;
  }
}
