/* quick_sqp.h: what quick_sqp.c needs before it, and what it provides.
 *
 * Needs (quick_sqp.program writes them, in this order, before this header):
 * - CasADi's generated code for the problem: casadi_int, casadi_real,
 *   CASADI_SYMBOL_EXPORT and the functions declared at the end of this file (the NLP's
 *   f, g and Jacobian; f and g; the convex Hessian; the condensed QP by DAQP; the
 *   model's map), each with its _checkout and _release;
 * - the macros checked below (sizes, tolerances, the return codes of quick_sqp.QuickCode);
 * - these constant arrays (static const, one line each; feasibility/quick_sqp.py):
 *   array int ROW_OF: the dynamics row defining each entry of w (-1: an input) (NW)
 *   array int UCOL_OF: the condensed column of each input of w (NW)
 *   array int X_INDEX: w's index of each state (NXS)
 *   array int U_INDEX: w's index of each input (NU)
 *   array int STATE_OF_ROW: w's index of the state each dynamics row defines (NXS)
 *   array int H_COLIND: the Hessian's column pointers
 *   array int H_ROW: the Hessian's row indices
 *   array double PMAT: P (QT_NX x QT_NX)
 *   array double X_MIN: the state box
 *   array double X_MAX: the state box
 *   array double U_MIN: the input box
 *   array double U_MAX: the input box
 *   array double LBZ: lower bounds of (w, g)
 *   array double UBZ: upper bounds of (w, g)
 *
 * Provides (quick_sqp.py binds each with ctypes, argtypes set):
 *   size_t satmpc_quick_work_doubles(void), satmpc_quick_work_ints(void): the workspace
 *     (QUICK_WS_FIELDS) a caller allocates once and passes to every call;
 *   int satmpc_quick_sqp(w0, p, z_out, iters, work, iwork, qp_failures);
 *   int satmpc_quick_test(x0, u, xs, iters, viol, work, iwork, qp_failures).
 * Both return an enum satmpc_quick_code (the QS_* values; quick_sqp.py handles each).
 *
 * It compiles on its own from what this header asks for, each macro and array given a
 * placeholder (tests/test_native_sources.py), so the list above is complete. */
#ifndef SATMPC_QUICK_SQP_H
#define SATMPC_QUICK_SQP_H

#ifndef NW
#error "quick_sqp.c needs NW, an integer (w's size (the multiple-shooting NLP))"
#endif
#ifndef NG
#error "quick_sqp.c needs NG, an integer (g's size)"
#endif
#ifndef NU
#error "quick_sqp.c needs NU, an integer (inputs in w, N NM)"
#endif
#ifndef NXS
#error "quick_sqp.c needs NXS, an integer (states in w, N NX)"
#endif
#ifndef NA
#error "quick_sqp.c needs NA, an integer (rows of the condensed QP's constraints: NG)"
#endif
#ifndef MAX_ITER
#error "quick_sqp.c needs MAX_ITER, an integer (SQP iterations)"
#endif
#ifndef MAX_ITER_LS
#error "quick_sqp.c needs MAX_ITER_LS, an integer (line-search halvings)"
#endif
#ifndef TOL_PR
#error "quick_sqp.c needs TOL_PR, a double (primal tolerance)"
#endif
#ifndef TOL_DU
#error "quick_sqp.c needs TOL_DU, a double (dual tolerance)"
#endif
#ifndef MIN_STEP
#error "quick_sqp.c needs MIN_STEP, a double (smallest line-search step)"
#endif
#ifndef SZ_IW
#error "quick_sqp.c needs SZ_IW, an integer (integer work of the generated functions)"
#endif
#ifndef SZ_W
#error "quick_sqp.c needs SZ_W, an integer (real work of the generated functions)"
#endif
#ifndef ARG_MAX
#error "quick_sqp.c needs ARG_MAX, an integer (largest argument count)"
#endif
#ifndef RES_MAX
#error "quick_sqp.c needs RES_MAX, an integer (largest result count)"
#endif
#ifndef QP_SZ_ARG
#error "quick_sqp.c needs QP_SZ_ARG, an integer (the QP function's arguments)"
#endif
#ifndef QP_SZ_RES
#error "quick_sqp.c needs QP_SZ_RES, an integer (the QP function's results)"
#endif
#ifndef QS_OK
#error "quick_sqp.c needs QS_OK, an integer (return code, quick_sqp.QuickCode.OK)"
#endif
#ifndef QS_EVAL_FAILED
#error "quick_sqp.c needs QS_EVAL_FAILED, an integer (return code, QuickCode.EVAL_FAILED)"
#endif
#ifndef QS_GUESS_NOT_FINITE
#error "quick_sqp.c needs QS_GUESS_NOT_FINITE, an integer (return code, QuickCode.GUESS_NOT_FINITE)"
#endif
#ifndef QS_INPUTS_NOT_FINITE
#error "quick_sqp.c needs QS_INPUTS_NOT_FINITE, an integer (return code, QuickCode.INPUTS_NOT_FINITE)"
#endif
#ifndef QT_NX
#error "quick_sqp.c needs QT_NX, an integer (states)"
#endif
#ifndef QT_NM
#error "quick_sqp.c needs QT_NM, an integer (inputs)"
#endif
#ifndef QT_N
#error "quick_sqp.c needs QT_N, an integer (horizon N)"
#endif
#ifndef ALPHA
#error "quick_sqp.c needs ALPHA, a double (terminal level alpha)"
#endif

int satmpc_fgj(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int satmpc_fgj_checkout(void);
void satmpc_fgj_release(int mem);
int satmpc_fg(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int satmpc_fg_checkout(void);
void satmpc_fg_release(int mem);
int satmpc_hess(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int satmpc_hess_checkout(void);
void satmpc_hess_release(int mem);
int satmpc_cqp(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int satmpc_cqp_checkout(void);
void satmpc_cqp_release(int mem);
int satmpc_qdyn(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int satmpc_qdyn_checkout(void);
void satmpc_qdyn_release(int mem);

#endif
