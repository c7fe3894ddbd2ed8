/* compiled_loop.h: what compiled_loop.c needs before it, and what it provides.
 *
 * Needs (CompiledLoop.program writes them, in this order, before this header):
 * - CasADi's generated code for the model's map: casadi_int, casadi_real,
 *   CASADI_SYMBOL_EXPORT and satmpc_dyn (declared at the end of this file); the
 *   closed loop's solver is not linked in: its address comes in p[P_solver];
 * - the index macros of its three buffers, one per name of compiled_loop.py's tables
 *   (the one place they are listed): I_<name> for INTS (iv, long long), D_<name> for
 *   DOUBLES (dv), P_<name> for POINTERS (p); tests/test_native_sources.py checks that
 *   every name this file uses is in those tables;
 * - the return codes checked below.
 *
 * Provides: int satmpc_loop(long long *iv, double *dv, void **p): runs the closed loop
 * until it ends (DONE: iv[I_status] says how) or a solve did not converge (FALLBACK: the
 * caller answers it through the fallback cascade and calls again). Nothing is allocated
 * here: every buffer is the caller's.
 *
 * It compiles on its own from what this header asks for, each macro and array given a
 * placeholder (tests/test_native_sources.py), so the list above is complete. */
#ifndef SATMPC_COMPILED_LOOP_H
#define SATMPC_COMPILED_LOOP_H

#ifndef DONE
#error "compiled_loop.c needs DONE, an integer (return code: the loop ended)"
#endif
#ifndef FALLBACK
#error "compiled_loop.c needs FALLBACK, an integer (return code: a solve for the caller)"
#endif

int satmpc_dyn(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);

#endif
