/* riccati_sqp.h: what riccati_sqp.c needs before it, and what it provides.
 *
 * Needs (riccati.program writes them, in this order, before this header):
 * - CasADi's generated code for the problem: the types casadi_int and casadi_real, the
 *   macro CASADI_SYMBOL_EXPORT and the two functions declared at the end of this file,
 *   satmpc_rstage (one stage: x+, df/dx, df/du, the Hessian of -nu'f) and satmpc_rdyn
 *   (the model's map);
 * - the macros checked below (sizes, tolerances, the terminal level);
 * - these constant arrays (static const, one line each; solvers/riccati.py):
 *   array double QW: Q (NX x NX, column-major)
 *   array double RW: R (NM x NM)
 *   array double PW: P (NX x NX)
 *   array double Q2: Q + Q'
 *   array double R2: R + R'
 *   array double P2: P + P'
 *   array double LBW: w's lower bounds (NW; -INFINITY: none)
 *   array double UBW: w's upper bounds (NW)
 *   array signed char HAS_LB: LBW finite (NW)
 *   array signed char HAS_UB: UBW finite (NW)
 *
 * Provides, in CasADi's calling convention (casadi.external and compiled_loop.c call it
 * as they call a generated solver): satmpc_riccati (w0, p, lam_w0, lam_g0) -> (w, g,
 * lam_w, lam_g, [primal, dual infeasibility]), with satmpc_riccati_work (its workspace
 * sizes: NESTED_IW, NESTED_W and the carving of RQ_WS_FIELDS), _n_in, _n_out, _name_in,
 * _name_out, _sparsity_in, _sparsity_out, _checkout, _release, _incref, _decref; and
 * satmpc_riccati_counts(long long out[2]): QPs answered by the predicted active set and
 * by the interior point method in this process. The internal steps return an enum
 * rq_code (riccati_sqp.c), which the SQP handles by its place (its comment says how);
 * the caller sees converged or not, in the kkt output.
 *
 * It compiles on its own from what this header asks for, each macro and array given a
 * placeholder (tests/test_native_sources.py), so the list above is complete. */
#ifndef SATMPC_RICCATI_SQP_H
#define SATMPC_RICCATI_SQP_H

#ifndef NX
#error "riccati_sqp.c needs NX, an integer (states)"
#endif
#ifndef NM
#error "riccati_sqp.c needs NM, an integer (inputs)"
#endif
#ifndef NH
#error "riccati_sqp.c needs NH, an integer (horizon N)"
#endif
#ifndef NW
#error "riccati_sqp.c needs NW, an integer (N (NX + NM), the multiple-shooting w)"
#endif
#ifndef NG
#error "riccati_sqp.c needs NG, an integer (N NX + 1, the dynamics and the terminal row)"
#endif
#ifndef MAX_ITER
#error "riccati_sqp.c needs MAX_ITER, an integer (SQP iterations)"
#endif
#ifndef MAX_ITER_LS
#error "riccati_sqp.c needs MAX_ITER_LS, an integer (line-search halvings)"
#endif
#ifndef MAX_REJECTED
#error "riccati_sqp.c needs MAX_REJECTED, an integer (rejected steps in a row before the SQP stops)"
#endif
#ifndef TOL_PR
#error "riccati_sqp.c needs TOL_PR, a double (primal tolerance)"
#endif
#ifndef TOL_DU
#error "riccati_sqp.c needs TOL_DU, a double (dual tolerance)"
#endif
#ifndef GAUSS_NEWTON
#error "riccati_sqp.c needs GAUSS_NEWTON, an integer (1: without the dynamics' curvature)"
#endif
#ifndef COMP_TOL
#error "riccati_sqp.c needs COMP_TOL, a double (complementarity of a converged iterate)"
#endif
#ifndef IPM_TOL_RES
#error "riccati_sqp.c needs IPM_TOL_RES, a double (interior point residual tolerance)"
#endif
#ifndef IPM_TOL_MU
#error "riccati_sqp.c needs IPM_TOL_MU, a double (interior point complementarity tolerance)"
#endif
#ifndef IPM_TOL_MU_LOOSE
#error "riccati_sqp.c needs IPM_TOL_MU_LOOSE, a double (its loose tolerance)"
#endif
#ifndef IPM_LOOSE
#error "riccati_sqp.c needs IPM_LOOSE, a double (residual for the loose tolerance)"
#endif
#ifndef IPM_MAX_ITER
#error "riccati_sqp.c needs IPM_MAX_ITER, an integer (interior point iterations)"
#endif
#ifndef ACT_THR
#error "riccati_sqp.c needs ACT_THR, a double (multiplier threshold of the predicted active set)"
#endif
#ifndef ACT_W
#error "riccati_sqp.c needs ACT_W, a double (bound distance of the predicted active set)"
#endif
#ifndef ACT_TOL
#error "riccati_sqp.c needs ACT_TOL, a double (the predicted active set's acceptance test)"
#endif
#ifndef ACT_MAX_ITER
#error "riccati_sqp.c needs ACT_MAX_ITER, an integer (its refinement iterations)"
#endif
#ifndef ACT_ROUNDS
#error "riccati_sqp.c needs ACT_ROUNDS, an integer (its rounds)"
#endif
#ifndef IPM_S0
#error "riccati_sqp.c needs IPM_S0, a double (initial slack)"
#endif
#ifndef IPM_T0
#error "riccati_sqp.c needs IPM_T0, a double (initial multiplier)"
#endif
#ifndef IPM_TAU
#error "riccati_sqp.c needs IPM_TAU, a double (fraction to the boundary)"
#endif
#ifndef ALPHA
#error "riccati_sqp.c needs ALPHA, a double (terminal level alpha)"
#endif
#ifndef RS_ARG
#error "riccati_sqp.c needs RS_ARG, an integer (satmpc_rstage's arguments)"
#endif
#ifndef RS_RES
#error "riccati_sqp.c needs RS_RES, an integer (satmpc_rstage's results)"
#endif
#ifndef RD_ARG
#error "riccati_sqp.c needs RD_ARG, an integer (satmpc_rdyn's arguments)"
#endif
#ifndef RD_RES
#error "riccati_sqp.c needs RD_RES, an integer (satmpc_rdyn's results)"
#endif
#ifndef NESTED_IW
#error "riccati_sqp.c needs NESTED_IW, an integer (integer work of the generated functions)"
#endif
#ifndef NESTED_W
#error "riccati_sqp.c needs NESTED_W, an integer (real work of the generated functions)"
#endif

int satmpc_rstage(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);
int satmpc_rdyn(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);

#endif
