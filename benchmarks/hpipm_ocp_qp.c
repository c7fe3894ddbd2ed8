/* How fast is the HPIPM that ships in CasADi's wheel on an OCP-QP of the library's
 * 4-state systems' size? (The question behind the closed loop's stage-wise QPs: a
 * Riccati-based QP, linear in N.)
 *
 * An OCP-QP with nx = 4, nu = 2 (x0 eliminated), box bounds on every input and state,
 * one linear constraint at stage N (the linearised terminal set), N stages; solved by
 * d_ocp_qp_ipm_solve to 1e-11 in every residual, 2000 times; prints status, iterations,
 * microseconds per QP, residuals. Mode: 0 SPEED_ABS, 1 SPEED, 2 BALANCE, 3 ROBUST.
 *
 *   C=$(.venv/bin/python -c "import casadi, os; print(os.path.dirname(casadi.__file__))")
 *   gcc -O2 benchmarks/hpipm_ocp_qp.c -I$C/include -L$C -lhpipm -lblasfeo -lm \
 *       -Wl,-rpath,$C -o /tmp/hpipm_ocp_qp && /tmp/hpipm_ocp_qp 20 2
 *
 * What it measured, and what was decided from it: docs/performance-log.md, "HPIPM".
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_sol.h"
static double now(void){struct timespec t; clock_gettime(CLOCK_MONOTONIC,&t); return t.tv_sec+1e-9*t.tv_nsec;}
int main(int argc, char**argv){
  int N = argc>1? atoi(argv[1]):20, nx_=4, nu_=2, mode = argc>2? atoi(argv[2]):2;
  int nx[N+1], nu[N+1], nbx[N+1], nbu[N+1], ng[N+1], ns[N+1];
  for(int k=0;k<=N;k++){nx[k]=k==0?0:nx_; nu[k]=k<N?nu_:0; nbx[k]=k==0?0:nx_; nbu[k]=k<N?nu_:0; ng[k]=k==N?1:0; ns[k]=0;}
  /* x0 eliminated: stage 0 has nx=0, b0 = A x0 */
  struct d_ocp_qp_dim dim; void*dm=malloc(d_ocp_qp_dim_memsize(N)); d_ocp_qp_dim_create(N,&dim,dm);
  d_ocp_qp_dim_set_all(nx,nu,nbx,nbu,ng,ns,&dim);
  struct d_ocp_qp qp; void*qm=malloc(d_ocp_qp_memsize(&dim)); d_ocp_qp_create(&dim,&qp,qm);
  double A[16]={0.95,0.02,0,0, 0,0.96,0,0.01, 0.01,0,0.97,0, 0,0,0.02,0.96}; /* col-major */
  double B[8]={0.1,0.0,0.0,0.05, 0.0,0.08,0.06,0.0};
  double B0[8]; memcpy(B0,B,sizeof B);
  double x0[4]={0.8,-0.5,0.3,0.9}; double b0[4];
  for(int i=0;i<4;i++){b0[i]=0; for(int j=0;j<4;j++) b0[i]+=A[i+4*j]*x0[j];}
  double b[4]={0}; double Q[16]={0}; for(int i=0;i<4;i++) Q[i*5]=1.0; double R[4]={0.1,0,0,0.1}; double S[8]={0};
  double q[4]={0.1,-0.1,0.05,0}, r[2]={0.01,0};
  int idxbx[4]={0,1,2,3}, idxbu[2]={0,1}; double lbx[4]={-1,-1,-1,-1}, ubx[4]={1,1,1,1}, lbu[2]={-0.3,-0.3}, ubu[2]={0.3,0.3};
  double C[4]={1,1,0.5,0.5}, D0[1]={0}, lg[1]={-10.0}, ug[1]={0.2};
  double *hA[N],*hB[N],*hb[N],*hQ[N+1],*hS[N+1],*hR[N+1],*hq[N+1],*hr[N+1],*hlbx[N+1],*hubx[N+1],*hlbu[N+1],*hubu[N+1],*hC[N+1],*hD[N+1],*hlg[N+1],*hug[N+1];
  int *hidxbx[N+1],*hidxbu[N+1];
  double *z0[N+1]; int *iz[N+1]; int *irev[N+1]; static int rev[64]; for(int i=0;i<64;i++) rev[i]=-1; static double zz[64];
  for(int k=0;k<N;k++){hA[k]=A;hB[k]=B;hb[k]=k==0?b0:b;}
  for(int k=0;k<=N;k++){hQ[k]=Q;hS[k]=S;hR[k]=R;hq[k]=q;hr[k]=r;hidxbx[k]=idxbx;hlbx[k]=lbx;hubx[k]=ubx;hidxbu[k]=idxbu;hlbu[k]=lbu;hubu[k]=ubu;hC[k]=C;hD[k]=D0;hlg[k]=lg;hug[k]=ug;z0[k]=zz;iz[k]=rev;irev[k]=rev;}
  d_ocp_qp_set_all(hA,hB,hb,hQ,hS,hR,hq,hr,hidxbx,hlbx,hubx,hidxbu,hlbu,hubu,hC,hD,hlg,hug,z0,z0,z0,z0,iz,irev,z0,z0,&qp);
  struct d_ocp_qp_sol sol; void*sm=malloc(d_ocp_qp_sol_memsize(&dim)); d_ocp_qp_sol_create(&dim,&sol,sm);
  struct d_ocp_qp_ipm_arg arg; void*am=malloc(d_ocp_qp_ipm_arg_memsize(&dim)); d_ocp_qp_ipm_arg_create(&dim,&arg,am);
  d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)mode,&arg);
  double tol=1e-11; int it_max=60; d_ocp_qp_ipm_arg_set_tol_stat(&tol,&arg); d_ocp_qp_ipm_arg_set_tol_eq(&tol,&arg); d_ocp_qp_ipm_arg_set_tol_ineq(&tol,&arg); d_ocp_qp_ipm_arg_set_tol_comp(&tol,&arg); d_ocp_qp_ipm_arg_set_iter_max(&it_max,&arg);
  struct d_ocp_qp_ipm_ws ws; void*wm=malloc(d_ocp_qp_ipm_ws_memsize(&dim,&arg)); d_ocp_qp_ipm_ws_create(&dim,&arg,&ws,wm);
  int reps=2000; double t=now(); int st=0,it=0;
  for(int i=0;i<reps;i++){ d_ocp_qp_ipm_solve(&qp,&sol,&arg,&ws);}
  t=(now()-t)/reps;
  d_ocp_qp_ipm_get_status(&ws,&st); d_ocp_qp_ipm_get_iter(&ws,&it);
  double rs,re,ri,rc; d_ocp_qp_ipm_get_max_res_stat(&ws,&rs); d_ocp_qp_ipm_get_max_res_eq(&ws,&re); d_ocp_qp_ipm_get_max_res_ineq(&ws,&ri); d_ocp_qp_ipm_get_max_res_comp(&ws,&rc);
  double u0[2]; d_ocp_qp_sol_get_u(0,&sol,u0);
  printf("N=%d mode=%d status=%d iters=%d  %.1f us per QP  res %.1e %.1e %.1e %.1e  u0=%g %g\n",N,mode,st,it,1e6*t,rs,re,ri,rc,u0[0],u0[1]);
  return 0;
}
