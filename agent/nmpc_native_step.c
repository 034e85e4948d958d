/* The bearing NMPC's whole real-time-iteration step in one call (agent/nmpc_native.py).
 *
 * Compiled once per problem shape into the same shared library as the CasADi-generated
 * functions nmpc_qp_data, nmpc_objective and nmpc_rollout (appended to their source); the
 * NMPC_* macros are prepended by agent/nmpc_native.py. One call of nmpc_native_step does
 * what BearingNmpc.solve does in Python: parameter packing and the input checks, the
 * yaw-frame initial state, the warm-start shift, the Gauss-Newton SQP iterations (QP data
 * from nmpc_qp_data, the stage-wise QP solved by HPIPM's OCP QP IPM called directly), the
 * finiteness, status and time-budget checks, the fallbacks and the stored plan. Every
 * buffer is allocated in nmpc_native_create.
 *
 * The QP keeps the stage structure: per stage Q, S, R, q, r, the dynamics A, B, b, the input
 * boxes (nbu = 4), x_0 fixed by an equality box at stage 0 (no other state bounds). The
 * Riccati solver also takes the soft constraints of issue 19 and the tilt bound (nmpc_soft:
 * separation, field of view and tilt, h + G^T dx_n + s >= 0, s >= 0, cost penalty * s, per
 * node n >= 1 and slot); the HPIPM path does not (NMPC_NG is 0; agent/nmpc.py refuses that
 * combination).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "hpipm_d_ocp_qp.h"
#include "hpipm_d_ocp_qp_dim.h"
#include "hpipm_d_ocp_qp_ipm.h"
#include "hpipm_d_ocp_qp_sol.h"

#define NX 10
#define NU 4
#define NSTAGE (NX + NU)
#define N_ NMPC_N
#define K_ NMPC_K
#define M_ NMPC_M
#define NV ((N_ + 1) * NX + N_ * NU)
#define NC ((N_ + 1) * NX)
#define NP_HEAD (NX + 3 * K_ + 3 * K_ + K_ + K_ + 3 + 1 + 3 * K_ + 3 * M_ + 3 * M_ + M_ + M_ + 3 * M_ + 2)
#define NSEPV (3 * (K_ + M_))
/* [head, configured tail, separation velocities, field-of-view slot flags (K)] */
#define NP (NP_HEAD + NMPC_TAIL + NSEPV + K_)
#define RAW_HEAD (4 + 3 + 3 * K_ + 3 * K_ + K_ + K_ + 3 + 3 + 3 * K_ + 1 + M_ + 3 * M_ + 3 * M_ + M_ + 3 * M_ + 2)
#define RAW_SIZE (RAW_HEAD + NSEPV + K_)
#define OUT_SIZE (8 + 3 * (N_ + 1))
#define NSEP NMPC_NSEP
#define NFOV NMPC_NFOV
#define NTILT_FACES 12 /* agent/nmpc_model.py TILT_FACES */
#define NSOFT (NMPC_NSEP + NMPC_NFOV + NTILT_FACES * N_) /* separation, field of view, tilt */

enum { SOLVER_HPIPM = 0, SOLVER_RICCATI = 1 };
enum { ST_OK = 0, ST_SHIFTED = 1, ST_HOVER = 2, ST_INVALID = 3 };
enum { PROF_PACK, PROF_GUESS, PROF_QP_DATA, PROF_QP_SET, PROF_HPIPM, /* PROF_HPIPM: the QP solve, either solver */ PROF_FINISH, PROF_TOTAL,
       PROF_CALLS, PROF_HPIPM_ITER, PROF_SIZE };

#define RIC_TOL_MU 1e-10
#define RIC_TOL_EQ 1e-10
#define NB (N_ * NU)

typedef struct {
    double P[(N_ + 1) * NX * NX], p[(N_ + 1) * NX];
    double K[N_ * NU * NX], G[N_ * NU * NX], L[N_ * NU * NU], kk[N_ * NU];
    double Rd[NB], rlin[NB];
    double x[(N_ + 1) * NX], u[NB], xn[(N_ + 1) * NX], un[NB];
    double sl[NB], su[NB], zl[NB], zu[NB], lb[NB], ub[NB];
    double dsl[NB], dsu[NB], dzl[NB], dzu[NB];
    /* soft constraints in use: t = h + G^T dx + s >= 0 (dual z1), s >= 0 (z2) */
    int act[NSOFT], nact;
    double ct[NSOFT], cs[NSOFT], cz1[NSOFT], cz2[NSOFT], rc1[NSOFT], rc2[NSOFT];
    double dct[NSOFT], dcs[NSOFT], dcz1[NSOFT], dcz2[NSOFT];
    double Qs[(N_ + 1) * NX * NX], qs[(N_ + 1) * NX];
    int iterations;
} ric_ws;

typedef struct {
    double states[(N_ + 1) * NX];
    double inputs[N_ * NU];
    double yaw, age;
    int valid;
} plan_t;

typedef struct {
    /* configuration */
    double lower[NU], upper[NU], hover[NU], tail[NMPC_TAIL];
    double period, interval, horizon, budget_ms;
    int sqp_iterations, cold_iterations, solver, iter_max;
    ric_ws ric;
    /* state between calls */
    plan_t plan, spare;
    /* per-call data */
    double p[NP], w[NV], g[NV], c[NC], rollout_u[N_ * NU], rollout_x[N_ * NX];
    double sep_h[NSOFT], sep_g[NX * NSOFT], sep_used[NSOFT], sep_pen[NSOFT];
    int sep_on;
    double *h_nz, *a_nz, g_nz[NV];
    int *h_dest, *a_dest, g_dest[NV];
    casadi_int h_nnz, a_nnz, g_nnz;
    double cost[(N_ + 1) * NX * NX + N_ * NU * NU + N_ * NU * NX];
    double dyn[N_ * NX * NX + N_ * NX * NU];
    double bu_low[NU], bu_up[NU], bx0[NX], du[NU], dx[NX];
    int idxbx0[NX], idxbu[NU];
    /* casadi work */
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *cw;
    /* hpipm */
    struct d_ocp_qp_dim dim;
    struct d_ocp_qp qp;
    struct d_ocp_qp_sol sol;
    struct d_ocp_qp_ipm_arg ipm_arg;
    struct d_ocp_qp_ipm_ws ws;
    void *hpipm_mem, *dim_mem, *ws_mem;
    double prof[PROF_SIZE];
    double last_p[NP], last_guess[NV];
} nmpc_native;

#define Q_AT(k) (self->cost + (k) * NX * NX)
#define R_AT(k) (self->cost + (N_ + 1) * NX * NX + (k) * NU * NU)
#define S_AT(k) (self->cost + (N_ + 1) * NX * NX + N_ * NU * NU + (k) * NU * NX)
#define A_AT(k) (self->dyn + (k) * NX * NX)
#define B_AT(k) (self->dyn + N_ * NX * NX + (k) * NX * NU)

static double now_ms(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e3 + t.tv_nsec * 1e-6;
}

/* ------------------------------------------------------------------ sizes, sparsity maps */

static void stage_of(casadi_int j, int *stage, int *is_input, int *local) {
    if (j >= (casadi_int)N_ * NSTAGE) {
        *stage = N_; *is_input = 0; *local = (int)(j - (casadi_int)N_ * NSTAGE);
        return;
    }
    *stage = (int)(j / NSTAGE);
    int l = (int)(j % NSTAGE);
    *is_input = l >= NX;
    *local = *is_input ? l - NX : l;
}

/* Destination of every H nonzero in self->cost (-1: the S^T half); 0 on success. */
static int map_hessian(nmpc_native *self) {
    const casadi_int *sp = nmpc_qp_data_sparsity_out(0);
    casadi_int ncol = sp[1];
    const casadi_int *colind = sp + 2, *row = sp + 3 + ncol;
    if (sp[0] != NV || ncol != NV || sp[2] != 0) return -1;
    self->h_nnz = colind[ncol];
    self->h_dest = malloc(sizeof(int) * (size_t)(self->h_nnz + 1));
    self->h_nz = malloc(sizeof(double) * (size_t)(self->h_nnz + 1));
    if (!self->h_dest || !self->h_nz) return -1;
    for (casadi_int j = 0; j < ncol; j++) {
        int sj, uj, lj;
        stage_of(j, &sj, &uj, &lj);
        for (casadi_int e = colind[j]; e < colind[j + 1]; e++) {
            int si, ui, li;
            stage_of(row[e], &si, &ui, &li);
            if (si != sj) return -2; /* cross-stage coupling: not a stage-wise QP */
            int dest;
            if (!ui && !uj) dest = (int)(Q_AT(si) - self->cost) + li + NX * lj;
            else if (ui && uj) dest = (int)(R_AT(si) - self->cost) + li + NU * lj;
            else if (ui && !uj) dest = (int)(S_AT(si) - self->cost) + li + NU * lj;
            else dest = -1;
            self->h_dest[e] = dest;
        }
    }
    return 0;
}

/* Destination of every constraint-Jacobian nonzero in self->dyn (-1: the -I and x_0 rows). */
static int map_jacobian(nmpc_native *self) {
    const casadi_int *sp = nmpc_qp_data_sparsity_out(2);
    casadi_int ncol = sp[1];
    const casadi_int *colind = sp + 2, *row = sp + 3 + ncol;
    if (sp[0] != NC || ncol != NV || sp[2] != 0) return -1;
    self->a_nnz = colind[ncol];
    self->a_dest = malloc(sizeof(int) * (size_t)(self->a_nnz + 1));
    self->a_nz = malloc(sizeof(double) * (size_t)(self->a_nnz + 1));
    if (!self->a_dest || !self->a_nz) return -1;
    for (casadi_int j = 0; j < ncol; j++) {
        int sj, uj, lj;
        stage_of(j, &sj, &uj, &lj);
        for (casadi_int e = colind[j]; e < colind[j + 1]; e++) {
            casadi_int r = row[e];
            int dest = -1;
            if (r < NX || r >= 2 * NX) { /* gap_k = F(x_k, u_k) - x_{k+1} */
                int k = r < NX ? 0 : (int)((r - NX) / NX), i = (int)(r % NX);
                if (sj == k && !uj) dest = (int)(A_AT(k) - self->dyn) + i + NX * lj;
                else if (sj == k && uj) dest = (int)(B_AT(k) - self->dyn) + i + NX * lj;
                else if (!(sj == k + 1 && !uj && lj == i)) return -2;
            } else if (!(sj == 0 && !uj && lj == (int)(r - NX))) {
                return -2; /* the x_0 - x0 rows are the identity on x_0 */
            }
            self->a_dest[e] = dest;
        }
    }
    return 0;
}

/* Row of every gradient nonzero (g = 2 J^T r is sparse: x_0 enters no residual); c is dense. */
static int map_vectors(nmpc_native *self) {
    const casadi_int *sp = nmpc_qp_data_sparsity_out(1);
    if (sp[0] != NV || sp[1] != 1) return -1;
    if (sp[2] == 1) { /* dense */
        self->g_nnz = NV;
        for (int i = 0; i < NV; i++) self->g_dest[i] = i;
    } else {
        self->g_nnz = sp[3];
        for (casadi_int e = 0; e < self->g_nnz; e++) self->g_dest[e] = (int)sp[4 + e];
    }
    const casadi_int *sc = nmpc_qp_data_sparsity_out(3);
    if (sc[0] != NC || sc[1] != 1) return -1;
    return (sc[2] == 1 || sc[3] == NC) ? 0 : -1;
}

static int alloc_casadi_work(nmpc_native *self) {
    casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0, a, r, i, w;
    nmpc_qp_data_work(&a, &r, &i, &w);
    sz_arg = a; sz_res = r; sz_iw = i; sz_w = w;
    nmpc_objective_work(&a, &r, &i, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (i > sz_iw) sz_iw = i;
    if (w > sz_w) sz_w = w;
    nmpc_rollout_work(&a, &r, &i, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (i > sz_iw) sz_iw = i;
    if (w > sz_w) sz_w = w;
    nmpc_soft_work(&a, &r, &i, &w);
    if (a > sz_arg) sz_arg = a;
    if (r > sz_res) sz_res = r;
    if (i > sz_iw) sz_iw = i;
    if (w > sz_w) sz_w = w;
    self->arg = malloc(sizeof(*self->arg) * (size_t)(sz_arg + 1));
    self->res = malloc(sizeof(*self->res) * (size_t)(sz_res + 1));
    self->iw = malloc(sizeof(casadi_int) * (size_t)(sz_iw + 1));
    self->cw = malloc(sizeof(casadi_real) * (size_t)(sz_w + 1));
    return (self->arg && self->res && self->iw && self->cw) ? 0 : -1;
}

static int create_hpipm(nmpc_native *self, int mode, int iter_max, int ric_alg) {
    int nx[N_ + 1], nu[N_ + 1], nbx[N_ + 1], nbu[N_ + 1], ng[N_ + 1], ns[N_ + 1];
    for (int k = 0; k <= N_; k++) {
        nx[k] = NX; nu[k] = k < N_ ? NU : 0; nbx[k] = k == 0 ? NX : 0;
        nbu[k] = k < N_ ? NU : 0; ng[k] = NMPC_NG; ns[k] = 0;
    }
    hpipm_size_t dim_size = d_ocp_qp_dim_memsize(N_);
    void *dim_mem = malloc(dim_size);
    if (!dim_mem) return -1;
    self->dim_mem = dim_mem;
    d_ocp_qp_dim_create(N_, &self->dim, dim_mem);
    d_ocp_qp_dim_set_all(nx, nu, nbx, nbu, ng, ns, &self->dim);
    hpipm_size_t qp_size = d_ocp_qp_memsize(&self->dim);
    hpipm_size_t sol_size = d_ocp_qp_sol_memsize(&self->dim);
    hpipm_size_t arg_size = d_ocp_qp_ipm_arg_memsize(&self->dim);
    char *mem = malloc(qp_size + sol_size + arg_size);
    if (!mem) return -1;
    self->hpipm_mem = mem;
    d_ocp_qp_create(&self->dim, &self->qp, mem);
    d_ocp_qp_sol_create(&self->dim, &self->sol, mem + qp_size);
    d_ocp_qp_ipm_arg_create(&self->dim, &self->ipm_arg, mem + qp_size + sol_size);
    d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)mode, &self->ipm_arg);
    d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &self->ipm_arg);
    if (ric_alg >= 0) d_ocp_qp_ipm_arg_set_ric_alg(&ric_alg, &self->ipm_arg);
    hpipm_size_t ws_size = d_ocp_qp_ipm_ws_memsize(&self->dim, &self->ipm_arg);
    void *ws_mem = malloc(ws_size);
    if (!ws_mem) return -1;
    self->ws_mem = ws_mem;
    d_ocp_qp_ipm_ws_create(&self->dim, &self->ipm_arg, &self->ws, ws_mem);
    for (int i = 0; i < NX; i++) self->idxbx0[i] = i;
    for (int i = 0; i < NU; i++) self->idxbu[i] = i;
    d_ocp_qp_set_idxbx(0, self->idxbx0, &self->qp);
    for (int k = 0; k < N_; k++) d_ocp_qp_set_idxbu(k, self->idxbu, &self->qp);
    return 0;
}

/* ------------------------------------------------------------------ geometry (as nmpc.py) */

static void quat_mul(const double *a, const double *b, double *out) {
    double r0 = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    double r1 = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    double r2 = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    double r3 = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
    out[0] = r0; out[1] = r1; out[2] = r2; out[3] = r3;
}

/* Rz(angle)^T v, in place on the first two components. */
static void turn_z(double *v, double angle) {
    double c = cos(angle), s = sin(angle), x = v[0], y = v[1];
    v[0] = c * x + s * y;
    v[1] = -s * x + c * y;
}

static double wrap(double a) { return atan2(sin(a), cos(a)); }

/* shift_plan of agent/nmpc.py: `from` seen dt later from a yaw frame turned by dyaw. */
static void shift(const plan_t *from, double dt, double dyaw, double interval, plan_t *to) {
    double ahead = dt / interval;
    int lower[N_ + 1];
    for (int i = 0; i <= N_; i++) {
        double query = i + ahead;
        int lo = (int)floor(query + 1e-9);
        if (lo > N_) lo = N_;
        int up = lo + 1 > N_ ? N_ : lo + 1;
        double f = query - lo;
        f = f < 0 ? 0 : (f > 1 ? 1 : f);
        lower[i] = lo;
        for (int j = 0; j < NX; j++)
            to->states[i * NX + j] = (1 - f) * from->states[lo * NX + j]
                                     + f * from->states[up * NX + j];
        double beyond = (query - N_ > 0 ? query - N_ : 0.0) * interval;
        for (int j = 0; j < 3; j++)
            to->states[i * NX + 7 + j] += beyond * from->states[N_ * NX + 4 + j];
    }
    for (int i = 0; i < N_; i++) {
        int src = lower[i] < N_ - 1 ? lower[i] : N_ - 1;
        memcpy(to->inputs + i * NU, from->inputs + src * NU, sizeof(double) * NU);
    }
    double half = -dyaw / 2, rot[4] = {cos(half), 0.0, 0.0, sin(half)};
    double p0[3] = {to->states[7], to->states[8], to->states[9]};
    for (int i = 0; i <= N_; i++) {
        double *x = to->states + i * NX;
        quat_mul(rot, x, x);
        double norm = sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3]);
        for (int j = 0; j < 4; j++) x[j] /= norm;
        turn_z(x + 4, dyaw);
        for (int j = 0; j < 3; j++) x[7 + j] -= p0[j];
        turn_z(x + 7, dyaw);
    }
    to->yaw = from->yaw + dyaw;
    to->age = from->age + dt;
    to->valid = 1;
}

/* ------------------------------------------------------------------ parameters (as nmpc.py) */

static int all_finite(const double *v, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* BearingNmpc.parameters_for on the raw inputs (layout: agent/nmpc_native.py RawLayout);
 * 0 and (p, psi0), or -1 for invalid inputs. */
static int pack(nmpc_native *self, const double *raw, double *psi0) {
    const double *q = raw, *v = raw + 4, *bear = raw + 7, *des = bear + 3 * K_;
    const double *wt = des + 3 * K_, *dh = wt + K_, *vd = dh + K_, *vf = vd + 3;
    const double *vn = vf + 3, *yaw_rate = vn + 3 * K_, *ow = yaw_rate + 1;
    const double *odir = ow + M_, *odes = odir + 3 * M_, *odh = odes + 3 * M_;
    const double *ovel = odh + M_, *agree = ovel + 3 * M_;
    double *p = self->p;
    double *pb = p + NX, *pd = pb + 3 * K_, *pw = pd + 3 * K_, *ph = pw + K_, *pvd = ph + K_;
    double *pyr = pvd + 3, *pvn = pyr + 1, *pod = pvn + 3 * K_, *poe = pod + 3 * M_;
    double *pow = poe + 3 * M_, *poh = pow + M_, *pov = poh + M_, *pag = pov + 3 * M_;
    for (int k = 0; k < K_; k++)
        if (!isfinite(wt[k]) || wt[k] < 0) return -1;
    for (int k = 0; k < K_; k++) {
        int used = wt[k] > 0;
        for (int j = 0; j < 3; j++) {
            pb[3 * k + j] = used ? bear[3 * k + j] : (j == 0);
            pd[3 * k + j] = used ? des[3 * k + j] : (j == 0);
        }
        ph[k] = used ? dh[k] : 1.0;
        pw[k] = sqrt(wt[k]);
    }
    if (!all_finite(q, 4) || !all_finite(v, 3) || !all_finite(pb, 6 * K_)
        || !all_finite(ph, K_) || !all_finite(vd, 3) || !all_finite(vn, 3 * K_)
        || !isfinite(*yaw_rate))
        return -1;
    double qn = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    if (qn < 1e-6) return -1;
    for (int k = 0; k < K_; k++)
        if (ph[k] <= 0) return -1;
    for (int k = 0; k < M_; k++) {
        int used = ow[k] > 0;
        for (int j = 0; j < 3; j++) {
            pod[3 * k + j] = used ? odir[3 * k + j] : (j == 0);
            poe[3 * k + j] = used ? odes[3 * k + j] : (j == 0);
            pov[3 * k + j] = used ? ovel[3 * k + j] : vf[j];
        }
        poh[k] = used ? odh[k] : 1.0;
        pow[k] = ow[k];
    }
    if (!all_finite(pod, 6 * M_) || !all_finite(pow, M_) || !all_finite(poh, M_)
        || !all_finite(pov, 3 * M_))
        return -1;
    for (int k = 0; k < M_; k++) {
        if (pow[k] < 0 || poh[k] <= 0) return -1;
        pow[k] = sqrt(pow[k]);
    }
    /* yaw_agreement_parameters: [wrapped offset, gain clipped to [0, 1]] */
    if (!isfinite(agree[0]) || !isfinite(agree[1])) return -1;
    pag[1] = agree[1] > 1 ? 1.0 : (agree[1] > 0 ? agree[1] : 0.0);
    pag[0] = pag[1] > 0 ? wrap(agree[0]) : 0.0;
    /* yaw_frame_state */
    double qu[4] = {q[0] / qn, q[1] / qn, q[2] / qn, q[3] / qn};
    double psi = atan2(2 * (qu[0] * qu[3] + qu[1] * qu[2]),
                       1 - 2 * (qu[2] * qu[2] + qu[3] * qu[3]));
    double rot[4] = {cos(-psi / 2), 0.0, 0.0, sin(-psi / 2)};
    quat_mul(rot, qu, p);
    p[4] = v[0]; p[5] = v[1]; p[6] = v[2];
    turn_z(p + 4, psi);
    p[7] = p[8] = p[9] = 0.0;
    memcpy(pvd, vd, sizeof(double) * 3);
    *pyr = *yaw_rate;
    memcpy(pvn, vn, sizeof(double) * 3 * K_);
    memcpy(p + NP_HEAD, self->tail, sizeof(double) * NMPC_TAIL);
    if (!all_finite(raw + RAW_HEAD, NSEPV)) return -1;
    memcpy(p + NP_HEAD + NMPC_TAIL, raw + RAW_HEAD, sizeof(double) * NSEPV);
    /* fov_slot_flags (BearingNmpc fov_slot_flags): finite and >= 0, > 0 counts as 1 */
    const double *fov = raw + RAW_HEAD + NSEPV;
    double *pfov = p + NP_HEAD + NMPC_TAIL + NSEPV;
    for (int k = 0; k < K_; k++) {
        if (!isfinite(fov[k]) || fov[k] < 0) return -1;
        pfov[k] = fov[k] > 0 ? 1.0 : 0.0;
    }
    *psi0 = psi;
    return 0;
}

/* ------------------------------------------------------------------ own Riccati QP solver
 *
 * The same stage-wise QP (x_0 fixed, input boxes) solved by a primal-dual interior-point
 * method (Mehrotra predictor-corrector) whose Newton systems are Riccati recursions, written
 * for NX = 10, NU = 4 so the compiler unrolls and vectorises them. When the equality-
 * constrained solution (one Riccati pass, no barrier) already satisfies every input bound it
 * is the QP's optimum (a convex QP whose bound multipliers are all zero) and is returned
 * as it is. Per-stage general constraints with slacks would add C^T diag C, D^T diag D and
 * C^T diag D to Q, R and S in ric_factor, as the input boxes add diag to R. */

/* Cholesky of a NU x NU column-major SPD matrix in place (lower); 0 on success. */
static int chol4(double *a) {
    for (int j = 0; j < NU; j++) {
        double d = a[j + NU * j];
        for (int k = 0; k < j; k++) d -= a[j + NU * k] * a[j + NU * k];
        if (!(d > 0)) return -1;
        d = sqrt(d);
        a[j + NU * j] = d;
        for (int i = j + 1; i < NU; i++) {
            double v = a[i + NU * j];
            for (int k = 0; k < j; k++) v -= a[i + NU * k] * a[j + NU * k];
            a[i + NU * j] = v / d;
        }
    }
    return 0;
}

/* Solve (L L^T) y = b in place. */
static void chol4_solve(const double *l, double *b) {
    for (int i = 0; i < NU; i++) {
        double v = b[i];
        for (int k = 0; k < i; k++) v -= l[i + NU * k] * b[k];
        b[i] = v / l[i + NU * i];
    }
    for (int i = NU - 1; i >= 0; i--) {
        double v = b[i];
        for (int k = i + 1; k < NU; k++) v -= l[k + NU * i] * b[k];
        b[i] = v / l[i + NU * i];
    }
}

/* The soft constraints' NX x NX term (column-major) onto a stage's Q. */
static void add_block(double *P, const double *block) {
    for (int i = 0; i < NX * NX; i++) P[i] += block[i];
}

/* Backward Riccati factorisation with R_k + diag(Rd_k) and Q_k + the soft constraints'
 * Qs_k (k >= 1); 0 on success. */
static int ric_factor(nmpc_native *self, ric_ws *r) {
    memcpy(r->P + N_ * NX * NX, Q_AT(N_), sizeof(double) * NX * NX);
    if (r->nact) add_block(r->P + N_ * NX * NX, r->Qs + N_ * NX * NX);
    double PA[NX * NX], PB[NX * NU];
    for (int k = N_ - 1; k >= 0; k--) {
        const double *P = r->P + (k + 1) * NX * NX, *A = A_AT(k), *B = B_AT(k);
        const double *Q = Q_AT(k), *R = R_AT(k), *S = S_AT(k);
        for (int j = 0; j < NX; j++)
            for (int i = 0; i < NX; i++) {
                double v = 0;
                for (int m = 0; m < NX; m++) v += P[i + NX * m] * A[m + NX * j];
                PA[i + NX * j] = v;
            }
        for (int j = 0; j < NU; j++)
            for (int i = 0; i < NX; i++) {
                double v = 0;
                for (int m = 0; m < NX; m++) v += P[i + NX * m] * B[m + NX * j];
                PB[i + NX * j] = v;
            }
        double *L = r->L + k * NU * NU, *G = r->G + k * NU * NX, *K = r->K + k * NU * NX;
        for (int j = 0; j < NU; j++)
            for (int i = 0; i < NU; i++) {
                double v = R[i + NU * j];
                for (int m = 0; m < NX; m++) v += B[m + NX * i] * PB[m + NX * j];
                L[i + NU * j] = v;
            }
        for (int i = 0; i < NU; i++) L[i + NU * i] += r->Rd[k * NU + i];
        for (int j = 0; j < NX; j++)
            for (int i = 0; i < NU; i++) {
                double v = S[i + NU * j];
                for (int m = 0; m < NX; m++) v += B[m + NX * i] * PA[m + NX * j];
                G[i + NU * j] = v;
            }
        if (chol4(L)) return -1;
        for (int j = 0; j < NX; j++) {
            double col[NU];
            for (int i = 0; i < NU; i++) col[i] = -G[i + NU * j];
            chol4_solve(L, col);
            for (int i = 0; i < NU; i++) K[i + NU * j] = col[i];
        }
        if (k == 0) break; /* x_0 is fixed: P_0 is not needed */
        double *Pk = r->P + k * NX * NX;
        for (int j = 0; j < NX; j++)
            for (int i = 0; i <= j; i++) {
                double v = Q[i + NX * j];
                for (int m = 0; m < NX; m++) v += A[m + NX * i] * PA[m + NX * j];
                for (int m = 0; m < NU; m++) v += G[m + NU * i] * K[m + NU * j];
                Pk[i + NX * j] = v;
                Pk[j + NX * i] = v;
            }
        if (r->nact) add_block(Pk, r->Qs + k * NX * NX);
    }
    return 0;
}

/* Backward vector pass and forward roll-out with linear input terms r_k + rlin_k: the
 * minimiser (xn, un) of the factorised problem, x_0 = x0. */
static void ric_solve(nmpc_native *self, ric_ws *r, const double *x0) {
    memcpy(r->p + N_ * NX, self->g + N_ * NSTAGE, sizeof(double) * NX);
    if (r->nact)
        for (int i = 0; i < NX; i++) r->p[N_ * NX + i] += r->qs[N_ * NX + i];
    for (int k = N_ - 1; k >= 0; k--) {
        const double *P = r->P + (k + 1) * NX * NX, *pn = r->p + (k + 1) * NX;
        const double *A = A_AT(k), *B = B_AT(k), *b = self->c + (k == 0 ? 0 : (k + 1) * NX);
        const double *q = self->g + k * NSTAGE, *rr = q + NX;
        double h[NX], rho[NU];
        for (int i = 0; i < NX; i++) {
            double v = pn[i];
            for (int m = 0; m < NX; m++) v += P[i + NX * m] * b[m];
            h[i] = v;
        }
        for (int i = 0; i < NU; i++) {
            double v = rr[i] + r->rlin[k * NU + i];
            for (int m = 0; m < NX; m++) v += B[m + NX * i] * h[m];
            rho[i] = -v;
        }
        chol4_solve(r->L + k * NU * NU, rho);
        memcpy(r->kk + k * NU, rho, sizeof(rho));
        if (k == 0) break;
        const double *G = r->G + k * NU * NX;
        double *pk = r->p + k * NX;
        for (int i = 0; i < NX; i++) {
            double v = q[i];
            for (int m = 0; m < NX; m++) v += A[m + NX * i] * h[m];
            for (int m = 0; m < NU; m++) v += G[m + NU * i] * rho[m];
            pk[i] = v;
        }
        if (r->nact)
            for (int i = 0; i < NX; i++) pk[i] += r->qs[k * NX + i];
    }
    memcpy(r->xn, x0, sizeof(double) * NX);
    for (int k = 0; k < N_; k++) {
        const double *x = r->xn + k * NX, *K = r->K + k * NU * NX;
        const double *A = A_AT(k), *B = B_AT(k), *b = self->c + (k == 0 ? 0 : (k + 1) * NX);
        double *u = r->un + k * NU, *xnext = r->xn + (k + 1) * NX;
        for (int i = 0; i < NU; i++) {
            double v = r->kk[k * NU + i];
            for (int m = 0; m < NX; m++) v += K[i + NU * m] * x[m];
            u[i] = v;
        }
        for (int i = 0; i < NX; i++) {
            double v = b[i];
            for (int m = 0; m < NX; m++) v += A[i + NX * m] * x[m];
            for (int m = 0; m < NU; m++) v += B[i + NX * m] * u[m];
            xnext[i] = v;
        }
    }
}

/* The IPM's linear input terms for complementarity targets rcl, rcu (see ric_qp). */
static void ric_linear_terms(ric_ws *r, const double *rcl, const double *rcu) {
    for (int i = 0; i < NB; i++) {
        double el = r->u[i] - r->lb[i] - r->sl[i], eu = r->ub[i] - r->u[i] - r->su[i];
        double dl = r->zl[i] / r->sl[i], du = r->zu[i] / r->su[i];
        r->rlin[i] = -r->zl[i] - rcl[i] / r->sl[i] + dl * el + r->zu[i] + rcu[i] / r->su[i]
                     - du * eu - r->Rd[i] * r->u[i];
    }
}

/* Slack and multiplier steps of the candidate (xn, un) for targets rcl, rcu. */
static void ric_dual_steps(ric_ws *r, const double *rcl, const double *rcu) {
    for (int i = 0; i < NB; i++) {
        double du = r->un[i] - r->u[i];
        r->dsl[i] = du + (r->u[i] - r->lb[i] - r->sl[i]);
        r->dsu[i] = -du + (r->ub[i] - r->u[i] - r->su[i]);
        r->dzl[i] = (rcl[i] - r->zl[i] * r->dsl[i]) / r->sl[i];
        r->dzu[i] = (rcu[i] - r->zu[i] * r->dsu[i]) / r->su[i];
    }
}

static double max_step(const double *v, const double *dv, double alpha) {
    for (int i = 0; i < NB; i++)
        if (dv[i] < 0 && -v[i] / dv[i] < alpha) alpha = -v[i] / dv[i];
    return alpha;
}

static double ric_alpha(ric_ws *r) {
    double a = max_step(r->sl, r->dsl, 1.0);
    a = max_step(r->su, r->dsu, a);
    a = max_step(r->zl, r->dzl, a);
    return max_step(r->zu, r->dzu, a);
}

/* The converged iterate's inputs into their bounds (they may be outside by the IPM's
 * tolerance, RIC_TOL_EQ) and its states rolled out again: exactly feasible. */
static void ric_project(nmpc_native *self, ric_ws *r, const double *x0) {
    for (int i = 0; i < NB; i++) r->u[i] = fmin(fmax(r->u[i], r->lb[i]), r->ub[i]);
    memcpy(r->x, x0, sizeof(double) * NX);
    for (int k = 0; k < N_; k++) {
        const double *x = r->x + k * NX, *u = r->u + k * NU;
        const double *A = A_AT(k), *B = B_AT(k), *b = self->c + (k == 0 ? 0 : (k + 1) * NX);
        double *xnext = r->x + (k + 1) * NX;
        for (int i = 0; i < NX; i++) {
            double v = b[i];
            for (int m = 0; m < NX; m++) v += A[i + NX * m] * x[m];
            for (int m = 0; m < NU; m++) v += B[i + NX * m] * u[m];
            xnext[i] = v;
        }
    }
}

/* ------------------------------------------------------------------ soft constraints
 *
 * Entry i of nmpc_soft (separation entries first, node n = 1 + i / (K + M), then field of
 * view, n = 1 + (i - NSEP) / K, then tilt, n = 1 + (i - NSEP - NFOV) / NTILT_FACES): h_i + G_i^T dx_n + s_i = t_i, t_i >= 0 (dual z1),
 * s_i >= 0 (dual z2), cost penalty_i * s_i: an exact L1 penalty on the violation of the
 * linearised constraint. Eliminating s, t and the duals from the Newton system leaves, per
 * entry, De G G^T on Q_n (De = D1 D2 / (D1 + D2), D1 = z1 / t, D2 = z2 / s) and a linear
 * term on q_n; the duals start at z1 = z2 = penalty / 2, so the s-stationarity
 * penalty - z1 - z2 = 0, linear, holds at every iterate. */

static int sep_stage(int i) {
    if (i < NSEP) return 1 + i / (K_ + M_);
    if (i < NSEP + NFOV) return 1 + (i - NSEP) / K_;
    return 1 + (i - NSEP - NFOV) / NTILT_FACES;
}

static double sep_value(const nmpc_native *self, const double *x, int i) {
    const double *g = self->sep_g + NX * i, *dx = x + sep_stage(i) * NX;
    double v = self->sep_h[i];
    for (int j = 0; j < NX; j++) v += g[j] * dx[j];
    return v;
}

/* The entries in use this QP (none when every soft constraint is off). */
static void sep_select(nmpc_native *self, ric_ws *r) {
    r->nact = 0;
    if (!self->sep_on) return;
    for (int i = 0; i < NSOFT; i++)
        if (self->sep_used[i] > 0 && self->sep_pen[i] > 0) r->act[r->nact++] = i;
}

/* Interior starting point from the barrier-free pass's x. */
static void sep_start(nmpc_native *self, ric_ws *r) {
    for (int a = 0; a < r->nact; a++) {
        int i = r->act[a];
        double c = sep_value(self, r->x, i), margin = 1e-2;
        r->cs[a] = fmax(-c, 0.0) + margin;
        r->ct[a] = c + r->cs[a];
        r->cz1[a] = r->cz2[a] = 0.5 * self->sep_pen[i];
    }
}

/* Qs = sum De G G^T per stage (depends on the iterate only, before each factorisation). */
static void sep_matrix(nmpc_native *self, ric_ws *r) {
    memset(r->Qs, 0, sizeof(r->Qs));
    for (int a = 0; a < r->nact; a++) {
        int i = r->act[a];
        double d1 = r->cz1[a] / r->ct[a], d2 = r->cz2[a] / r->cs[a], de = d1 * d2 / (d1 + d2);
        const double *g = self->sep_g + NX * i;
        double *block = r->Qs + sep_stage(i) * NX * NX;
        for (int c = 0; c < NX; c++) {
            if (g[c] == 0.0) continue;
            for (int b = 0; b < NX; b++) block[b + NX * c] += de * g[b] * g[c];
        }
    }
}

/* The linear terms qs for complementarity targets rc1, rc2. */
static void sep_linear(nmpc_native *self, ric_ws *r) {
    memset(r->qs, 0, sizeof(r->qs));
    for (int a = 0; a < r->nact; a++) {
        int i = r->act[a];
        double t = r->ct[a], s = r->cs[a], z1 = r->cz1[a], z2 = r->cz2[a];
        double d1 = z1 / t, d2 = z2 / s, de = d1 * d2 / (d1 + d2);
        double b0 = self->sep_pen[i] - z1 - z2 - r->rc1[a] / t - r->rc2[a] / s;
        double coef = z1 + r->rc1[a] / t + d1 * b0 / (d1 + d2)
                      - de * (self->sep_h[i] + s - t);
        const double *g = self->sep_g + NX * i;
        double *q = r->qs + sep_stage(i) * NX;
        for (int b = 0; b < NX; b++) q[b] -= g[b] * coef;
    }
}

/* Slack and dual steps of the candidate xn for targets rc1, rc2. */
static void sep_steps(nmpc_native *self, ric_ws *r) {
    for (int a = 0; a < r->nact; a++) {
        int i = r->act[a];
        double t = r->ct[a], s = r->cs[a], z1 = r->cz1[a], z2 = r->cz2[a];
        double d1 = z1 / t, d2 = z2 / s;
        double b0 = self->sep_pen[i] - z1 - z2 - r->rc1[a] / t - r->rc2[a] / s;
        double lin = sep_value(self, r->xn, i) + s - t;
        r->dcs[a] = -(b0 + d1 * lin) / (d1 + d2);
        r->dct[a] = lin + r->dcs[a];
        r->dcz1[a] = (r->rc1[a] - z1 * r->dct[a]) / t;
        r->dcz2[a] = (r->rc2[a] - z2 * r->dcs[a]) / s;
    }
}

static double sep_max_step(const double *v, const double *dv, int n, double alpha) {
    for (int i = 0; i < n; i++)
        if (dv[i] < 0 && -v[i] / dv[i] < alpha) alpha = -v[i] / dv[i];
    return alpha;
}

static double sep_alpha(ric_ws *r, double alpha) {
    alpha = sep_max_step(r->ct, r->dct, r->nact, alpha);
    alpha = sep_max_step(r->cs, r->dcs, r->nact, alpha);
    alpha = sep_max_step(r->cz1, r->dcz1, r->nact, alpha);
    return sep_max_step(r->cz2, r->dcz2, r->nact, alpha);
}

/* The QP of scatter()'s data (and the soft separation entries in use): step (dx, du) into
 * r->x, r->u; 0 on success. */
static int ric_qp(nmpc_native *self, ric_ws *r, int iter_max) {
    const double *x0 = self->bx0;
    for (int k = 0; k < N_; k++)
        for (int i = 0; i < NU; i++) {
            r->lb[k * NU + i] = self->lower[i] - self->w[k * NSTAGE + NX + i];
            r->ub[k * NU + i] = self->upper[i] - self->w[k * NSTAGE + NX + i];
        }
    memset(r->Rd, 0, sizeof(r->Rd));
    memset(r->rlin, 0, sizeof(r->rlin));
    sep_select(self, r);
    int nact = r->nact;
    r->nact = 0; /* the barrier-free pass ignores the separation */
    r->iterations = 1;
    if (ric_factor(self, r)) return -1;
    ric_solve(self, r, x0);
    int inside = 1;
    for (int i = 0; i < NB; i++)
        if (!(r->un[i] >= r->lb[i] && r->un[i] <= r->ub[i])) inside = 0;
    r->nact = nact;
    for (int a = 0; a < nact && inside; a++)
        if (!(sep_value(self, r->xn, r->act[a]) >= 0)) inside = 0;
    memcpy(r->x, r->xn, sizeof(r->x));
    memcpy(r->u, r->un, sizeof(r->u));
    if (inside) return 0;
    sep_start(self, r);
    const double m = 2.0 * NB + 2.0 * nact;
    for (int i = 0; i < NB; i++) {
        double margin = 1e-2 * (r->ub[i] - r->lb[i]) + 1e-8;
        r->sl[i] = fmax(r->u[i] - r->lb[i], margin);
        r->su[i] = fmax(r->ub[i] - r->u[i], margin);
        r->zl[i] = 1.0;
        r->zu[i] = 1.0;
    }
    double rcl[NB], rcu[NB];
    for (int it = 0; it < iter_max; it++) {
        r->iterations++;
        double mu = 0;
        for (int i = 0; i < NB; i++) {
            r->Rd[i] = r->zl[i] / r->sl[i] + r->zu[i] / r->su[i];
            mu += r->sl[i] * r->zl[i] + r->su[i] * r->zu[i];
            rcl[i] = -r->sl[i] * r->zl[i];
            rcu[i] = -r->su[i] * r->zu[i];
        }
        for (int c = 0; c < nact; c++) {
            mu += r->ct[c] * r->cz1[c] + r->cs[c] * r->cz2[c];
            r->rc1[c] = -r->ct[c] * r->cz1[c];
            r->rc2[c] = -r->cs[c] * r->cz2[c];
        }
        mu /= m;
        if (nact) sep_matrix(self, r);
        if (ric_factor(self, r)) return -1;
        ric_linear_terms(r, rcl, rcu);              /* predictor (affine) */
        if (nact) sep_linear(self, r);
        ric_solve(self, r, x0);
        ric_dual_steps(r, rcl, rcu);
        if (nact) sep_steps(self, r);
        double a = sep_alpha(r, ric_alpha(r)), mu_aff = 0;
        for (int i = 0; i < NB; i++)
            mu_aff += (r->sl[i] + a * r->dsl[i]) * (r->zl[i] + a * r->dzl[i])
                      + (r->su[i] + a * r->dsu[i]) * (r->zu[i] + a * r->dzu[i]);
        for (int c = 0; c < nact; c++)
            mu_aff += (r->ct[c] + a * r->dct[c]) * (r->cz1[c] + a * r->dcz1[c])
                      + (r->cs[c] + a * r->dcs[c]) * (r->cz2[c] + a * r->dcz2[c]);
        mu_aff /= m;
        double sigma = mu_aff / mu;
        sigma = sigma * sigma * sigma;
        for (int i = 0; i < NB; i++) {                /* corrector */
            rcl[i] += sigma * mu - r->dsl[i] * r->dzl[i];
            rcu[i] += sigma * mu - r->dsu[i] * r->dzu[i];
        }
        for (int c = 0; c < nact; c++) {
            r->rc1[c] += sigma * mu - r->dct[c] * r->dcz1[c];
            r->rc2[c] += sigma * mu - r->dcs[c] * r->dcz2[c];
        }
        ric_linear_terms(r, rcl, rcu);
        if (nact) sep_linear(self, r);
        ric_solve(self, r, x0);
        ric_dual_steps(r, rcl, rcu);
        if (nact) sep_steps(self, r);
        a = fmin(1.0, 0.995 * sep_alpha(r, ric_alpha(r)));
        for (int i = 0; i < (N_ + 1) * NX; i++) r->x[i] += a * (r->xn[i] - r->x[i]);
        double gap = 0, infeasible = 0;
        for (int i = 0; i < NB; i++) {
            r->u[i] += a * (r->un[i] - r->u[i]);
            r->sl[i] += a * r->dsl[i];
            r->su[i] += a * r->dsu[i];
            r->zl[i] += a * r->dzl[i];
            r->zu[i] += a * r->dzu[i];
            gap += r->sl[i] * r->zl[i] + r->su[i] * r->zu[i];
            infeasible = fmax(infeasible, fabs(r->u[i] - r->lb[i] - r->sl[i]));
            infeasible = fmax(infeasible, fabs(r->ub[i] - r->u[i] - r->su[i]));
        }
        for (int c = 0; c < nact; c++) {
            r->ct[c] += a * r->dct[c];
            r->cs[c] += a * r->dcs[c];
            r->cz1[c] += a * r->dcz1[c];
            r->cz2[c] += a * r->dcz2[c];
            gap += r->ct[c] * r->cz1[c] + r->cs[c] * r->cz2[c];
            infeasible = fmax(infeasible, fabs(sep_value(self, r->x, r->act[c]) + r->cs[c]
                                               - r->ct[c]));
        }
        if (gap / m < RIC_TOL_MU && infeasible < RIC_TOL_EQ && a > 0.9) {
            ric_project(self, r, x0);
            return 0;
        }
        if (!isfinite(gap)) return -1;
    }
    return -1;
}

/* ------------------------------------------------------------------ the SQP */

static void merge(const plan_t *plan, double *w) {
    for (int k = 0; k < N_; k++) {
        memcpy(w + k * NSTAGE, plan->states + k * NX, sizeof(double) * NX);
        memcpy(w + k * NSTAGE + NX, plan->inputs + k * NU, sizeof(double) * NU);
    }
    memcpy(w + N_ * NSTAGE, plan->states + N_ * NX, sizeof(double) * NX);
}

static void split(const double *w, plan_t *plan) {
    for (int k = 0; k < N_; k++) {
        memcpy(plan->states + k * NX, w + k * NSTAGE, sizeof(double) * NX);
        memcpy(plan->inputs + k * NU, w + k * NSTAGE + NX, sizeof(double) * NU);
    }
    memcpy(plan->states + N_ * NX, w + N_ * NSTAGE, sizeof(double) * NX);
}

/* Shifted previous plan, or a hover roll-out from x(0) on a cold start; into self->w. */
static int initial_guess(nmpc_native *self, double psi0) {
    plan_t *guess = &self->spare;
    if (!self->plan.valid) {
        for (int k = 0; k < N_; k++) memcpy(self->rollout_u + k * NU, self->hover, sizeof(double) * NU);
        self->arg[0] = self->p;
        self->arg[1] = self->rollout_u;
        self->res[0] = self->rollout_x;
        if (nmpc_rollout(self->arg, self->res, self->iw, self->cw, 0)) return -1;
        memcpy(guess->states + NX, self->rollout_x, sizeof(double) * N_ * NX);
        memcpy(guess->inputs, self->rollout_u, sizeof(double) * N_ * NU);
    } else {
        shift(&self->plan, self->period, wrap(psi0 - self->plan.yaw), self->interval, guess);
    }
    memcpy(guess->states, self->p, sizeof(double) * NX);
    for (int k = 0; k < N_; k++)
        for (int i = 0; i < NU; i++) {
            double u = guess->inputs[k * NU + i];
            guess->inputs[k * NU + i] = u < self->lower[i] ? self->lower[i]
                                        : (u > self->upper[i] ? self->upper[i] : u);
        }
    merge(guess, self->w);
    return 0;
}

/* The QP data of nmpc_qp_data into the stage matrices. */
static void scatter(nmpc_native *self) {
    memset(self->cost, 0, sizeof(self->cost));
    memset(self->dyn, 0, sizeof(self->dyn));
    for (casadi_int e = 0; e < self->h_nnz; e++)
        if (self->h_dest[e] >= 0) self->cost[self->h_dest[e]] = self->h_nz[e];
    for (casadi_int e = 0; e < self->a_nnz; e++)
        if (self->a_dest[e] >= 0) self->dyn[self->a_dest[e]] = self->a_nz[e];
    memset(self->g, 0, sizeof(self->g));
    for (casadi_int e = 0; e < self->g_nnz; e++) self->g[self->g_dest[e]] = self->g_nz[e];
    for (int i = 0; i < NX; i++) self->bx0[i] = -self->c[NX + i]; /* x_0 + dx_0 = x0 */
}

static void hpipm_set(nmpc_native *self) {
    struct d_ocp_qp *qp = &self->qp;
    for (int k = 0; k <= N_; k++) {
        double *g = self->g + k * NSTAGE;
        d_ocp_qp_set_Q(k, Q_AT(k), qp);
        d_ocp_qp_set_q(k, g, qp);
        if (k == N_) break;
        const double *u = self->w + k * NSTAGE + NX;
        const double *gap = self->c + (k == 0 ? 0 : (k + 1) * NX);
        d_ocp_qp_set_R(k, R_AT(k), qp);
        d_ocp_qp_set_S(k, S_AT(k), qp);
        d_ocp_qp_set_r(k, g + NX, qp);
        d_ocp_qp_set_A(k, A_AT(k), qp);
        d_ocp_qp_set_B(k, B_AT(k), qp);
        d_ocp_qp_set_b(k, (double *)gap, qp);
        for (int i = 0; i < NU; i++) {
            self->bu_low[i] = self->lower[i] - u[i];
            self->bu_up[i] = self->upper[i] - u[i];
        }
        d_ocp_qp_set_lbu(k, self->bu_low, qp);
        d_ocp_qp_set_ubu(k, self->bu_up, qp);
    }
    d_ocp_qp_set_lbx(0, self->bx0, qp);
    d_ocp_qp_set_ubx(0, self->bx0, qp);
}

/* One QP by HPIPM, its step added to self->w; 0 on success. */
static int hpipm_step(nmpc_native *self) {
    hpipm_set(self);
    d_ocp_qp_ipm_solve(&self->qp, &self->sol, &self->ipm_arg, &self->ws);
    int status, hpipm_iter;
    d_ocp_qp_ipm_get_status(&self->ws, &status);
    d_ocp_qp_ipm_get_iter(&self->ws, &hpipm_iter);
    self->prof[PROF_HPIPM_ITER] += hpipm_iter;
    if (status != 0) return -1;
    for (int k = 0; k <= N_; k++) {
        double *wk = self->w + k * NSTAGE;
        d_ocp_qp_sol_get_x(k, &self->sol, self->dx);
        for (int i = 0; i < NX; i++) wk[i] += self->dx[i];
        if (k == N_) break;
        d_ocp_qp_sol_get_u(k, &self->sol, self->du);
        for (int i = 0; i < NU; i++) wk[NX + i] += self->du[i];
    }
    return 0;
}

/* One QP by the Riccati IPM above, its step added to self->w; 0 on success. */
static int riccati_step(nmpc_native *self) {
    ric_ws *r = &self->ric;
    int failed = ric_qp(self, r, self->iter_max);
    self->prof[PROF_HPIPM_ITER] += r->iterations;
    if (failed) return -1;
    for (int k = 0; k <= N_; k++) {
        double *wk = self->w + k * NSTAGE;
        for (int i = 0; i < NX; i++) wk[i] += r->x[k * NX + i];
        if (k == N_) break;
        for (int i = 0; i < NU; i++) wk[NX + i] += r->u[k * NU + i];
    }
    return 0;
}

/* Gauss-Newton SQP with full steps on self->w; returns iterations done, -1-done on failure. */
static int iterate(nmpc_native *self, int iterations) {
    double t;
    for (int done = 0; done < iterations; done++) {
        double cost_unused;
        t = now_ms();
        self->arg[0] = self->w;
        self->arg[1] = self->p;
        self->res[0] = self->h_nz;
        self->res[1] = self->g_nz;
        self->res[2] = self->a_nz;
        self->res[3] = self->c;
        self->res[4] = &cost_unused;
        if (nmpc_qp_data(self->arg, self->res, self->iw, self->cw, 0)) return -1 - done;
        if (self->sep_on) {
            self->res[0] = self->sep_h;
            self->res[1] = self->sep_g;
            self->res[2] = self->sep_used;
            self->res[3] = self->sep_pen;
            if (nmpc_soft(self->arg, self->res, self->iw, self->cw, 0)) return -1 - done;
        }
        double t2 = now_ms();
        self->prof[PROF_QP_DATA] += t2 - t;
        scatter(self);
        double t3 = now_ms();
        self->prof[PROF_QP_SET] += t3 - t2;
        int failed = self->solver == SOLVER_RICCATI ? riccati_step(self) : hpipm_step(self);
        self->prof[PROF_HPIPM] += now_ms() - t3;
        if (failed) return -1 - done;
    }
    return all_finite(self->w, NV) ? iterations : -1 - iterations;
}

/* ------------------------------------------------------------------ results */

static void write_result(double *out, const double *u, int status, int iterations,
                         double solve_ms, double cost, const plan_t *plan) {
    memcpy(out, u, sizeof(double) * NU);
    out[4] = status;
    out[5] = iterations;
    out[6] = solve_ms;
    out[7] = cost;
    for (int i = 0; i <= N_; i++)
        for (int j = 0; j < 3; j++)
            out[8 + 3 * i + j] = plan ? plan->states[i * NX + 7 + j] : 0.0;
}

/* BearingNmpc._fallback: the previous plan shifted by one period, else hover. */
static void fallback(nmpc_native *self, int status, int have_psi0, double psi0, double start,
                     int iterations, double *out) {
    plan_t *plan = &self->plan;
    if (plan->valid && plan->age + self->period < self->horizon - self->interval) {
        double dyaw = have_psi0 ? wrap(psi0 - plan->yaw) : 0.0;
        shift(plan, self->period, dyaw, self->interval, &self->spare);
        *plan = self->spare;
        write_result(out, plan->inputs, status, iterations, now_ms() - start, INFINITY, plan);
    } else {
        plan->valid = 0;
        status = status == ST_INVALID ? ST_INVALID : ST_HOVER;
        write_result(out, self->hover, status, iterations, now_ms() - start, INFINITY, NULL);
    }
}

/* ------------------------------------------------------------------ the exported API */

void nmpc_native_free(void *handle) {
    nmpc_native *self = handle;
    if (!self) return;
    free(self->h_nz); free(self->h_dest); free(self->a_nz); free(self->a_dest);
    free(self->arg); free(self->res); free(self->iw); free(self->cw);
    free(self->hpipm_mem); free(self->dim_mem); free(self->ws_mem);
    free(self);
}

int nmpc_native_sizes(int *out) {
    out[0] = N_; out[1] = K_; out[2] = M_; out[3] = NP; out[4] = RAW_SIZE; out[5] = OUT_SIZE;
    out[6] = PROF_SIZE; out[7] = NV;
    return 0;
}

/* config: lower[4], upper[4], hover[4], period, interval, horizon, budget_ms, sqp, cold,
 * hpipm mode, QP iter_max, Riccati algorithm (-1: the mode's), QP solver (0 HPIPM,
 * 1 the Riccati IPM), tail[NMPC_TAIL]. NULL when the layout is not stage-wise. */
void *nmpc_native_create(const double *config) {
    nmpc_native *self = calloc(1, sizeof(nmpc_native));
    if (!self) return NULL;
    memcpy(self->lower, config, sizeof(double) * NU);
    memcpy(self->upper, config + 4, sizeof(double) * NU);
    memcpy(self->hover, config + 8, sizeof(double) * NU);
    self->period = config[12];
    self->interval = config[13];
    self->horizon = config[14];
    self->budget_ms = config[15];
    self->sqp_iterations = (int)config[16];
    self->cold_iterations = (int)config[17];
    int mode = (int)config[18], iter_max = (int)config[19], ric_alg = (int)config[20];
    self->iter_max = iter_max;
    self->solver = (int)config[21];
    memcpy(self->tail, config + 22, sizeof(double) * NMPC_TAIL);
    /* the tail ends with separation_min_m, separation_penalty, fov_cos_half, fov_penalty,
     * tilt_sin_half, tilt_penalty (agent/nmpc_model.py parameter_sizes) */
    const double *soft = self->tail + NMPC_TAIL - 6;
    self->sep_on = (soft[0] > 0 && soft[1] > 0) || soft[3] > 0 || soft[5] > 0;
    if (map_hessian(self) || map_jacobian(self) || map_vectors(self) || alloc_casadi_work(self)
        || create_hpipm(self, mode, iter_max, ric_alg)) {
        free(self->h_nz); free(self->h_dest); free(self->a_nz); free(self->a_dest);
        free(self->arg); free(self->res); free(self->iw); free(self->cw);
        free(self->hpipm_mem); free(self->dim_mem); free(self->ws_mem);
        free(self);
        return NULL;
    }
    return self;
}

void nmpc_native_reset(void *handle) { ((nmpc_native *)handle)->plan.valid = 0; }

/* The stored plan: states (N+1, 10), inputs (N, 4), [yaw, age]; returns 1 if there is one. */
int nmpc_native_plan(void *handle, double *states, double *inputs, double *yaw_age) {
    nmpc_native *self = handle;
    if (!self->plan.valid) return 0;
    memcpy(states, self->plan.states, sizeof(self->plan.states));
    memcpy(inputs, self->plan.inputs, sizeof(self->plan.inputs));
    yaw_age[0] = self->plan.yaw;
    yaw_age[1] = self->plan.age;
    return 1;
}

/* Last call's parameter vector and initial guess (tests). */
void nmpc_native_last(void *handle, double *p, double *guess) {
    nmpc_native *self = handle;
    memcpy(p, self->last_p, sizeof(self->last_p));
    memcpy(guess, self->last_guess, sizeof(self->last_guess));
}

/* Accumulated time per part (ms), calls and HPIPM iterations; zeroed when reset != 0. */
void nmpc_native_profile(void *handle, double *out, int reset) {
    nmpc_native *self = handle;
    memcpy(out, self->prof, sizeof(self->prof));
    if (reset) memset(self->prof, 0, sizeof(self->prof));
}

/* One step. raw: the inputs (RAW_SIZE), invalid != 0: they could not be read (a fallback).
 * out: command[4], status, iterations, solve_ms, cost, predicted positions (N+1, 3). */
int nmpc_native_step(void *handle, const double *raw, int invalid, double *out) {
    nmpc_native *self = handle;
    double start = now_ms(), psi0 = 0.0;
    self->prof[PROF_CALLS] += 1;
    if (invalid || pack(self, raw, &psi0)) {
        fallback(self, ST_INVALID, 0, 0.0, start, 0, out);
        self->prof[PROF_TOTAL] += now_ms() - start;
        return (int)out[4];
    }
    double t = now_ms();
    self->prof[PROF_PACK] += t - start;
    int cold = !self->plan.valid;
    if (initial_guess(self, psi0)) {
        fallback(self, ST_SHIFTED, 1, psi0, start, 0, out);
        self->prof[PROF_TOTAL] += now_ms() - start;
        return (int)out[4];
    }
    memcpy(self->last_p, self->p, sizeof(self->p));
    memcpy(self->last_guess, self->w, sizeof(self->w));
    double t2 = now_ms();
    self->prof[PROF_GUESS] += t2 - t;
    int done = iterate(self, cold ? self->cold_iterations : self->sqp_iterations);
    double t3 = now_ms();
    double solve_ms = t3 - start;
    if (done < 0) {
        fallback(self, ST_SHIFTED, 1, psi0, start, -1 - done, out);
        self->prof[PROF_TOTAL] += now_ms() - start;
        return (int)out[4];
    }
    split(self->w, &self->spare);
    self->spare.yaw = psi0;
    self->spare.age = 0.0;
    self->spare.valid = 1;
    if (solve_ms > self->budget_ms && !cold) {
        plan_t fresh = self->spare;
        fallback(self, ST_SHIFTED, 1, psi0, start, done, out);
        self->plan = fresh; /* the late plan is still the best warm start */
        self->prof[PROF_TOTAL] += now_ms() - start;
        return (int)out[4];
    }
    self->plan = self->spare;
    double cost = INFINITY;
    self->arg[0] = self->w;
    self->arg[1] = self->p;
    self->res[0] = &cost;
    if (nmpc_objective(self->arg, self->res, self->iw, self->cw, 0)) cost = NAN;
    write_result(out, self->plan.inputs, ST_OK, done, solve_ms, cost, &self->plan);
    double end = now_ms();
    self->prof[PROF_FINISH] += end - t3;
    self->prof[PROF_TOTAL] += end - start;
    return ST_OK;
}
