/*
 * Surface side of the structural component, beside the ROM kernel:
 * the modal load of the nodal pressure and the kinematics on the surface
 * nodes, fused with rk_step (rs_step) or rk_step_ec (rs_step_ec) so that a
 * component step is one call.
 *
 * Not part of the rom_kernel.h API (the FMU does not use it): the Python
 * binding (components/structure/kernel.py) compiles it into the same library.
 *
 *   F    = negT p + Fpc                     negT (n, N) row-major = -T
 *   out  = [phi^T q, phix^T q, phi^T v, q, v]   phi, phix (n, N) row-major
 *
 * Fixed summation order (mode by mode, nodes vectorized), so the same inputs
 * give the same bits whichever entry point computes them.
 */
#include <string.h>

#include "rom_kernel.h"

/* Fused multiply-adds where the target has them (-std=c99 turns contraction
 * off by default): every entry point below shares these loops, so the bits
 * agree between them whatever the compiler does. */
#if defined(__clang__)
#pragma clang fp contract(fast)
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=fast")
#endif

#if (defined(__GNUC__) || defined(__clang__)) && !defined(RK_NO_VEC)
/* four doubles; aligned(8) allows unaligned loads and stores */
typedef double rs_vec __attribute__((vector_size(4 * sizeof(double)), aligned(8)));
#define RS_VEC(p) (*(const rs_vec *)(p))
#define RS_HAVE_VEC 1
#endif

void rs_load(int n, int N, const double *restrict negT, const double *restrict Fpc,
             const double *restrict p, double *restrict F)
{
    for (int j = 0; j < n; ++j) {
        const double *restrict row = negT + (size_t)j * N;
        int i = 0;
        double s = 0.0;
#ifdef RS_HAVE_VEC
        /* eight independent accumulators hide the add latency */
        rs_vec a[8];
        for (int k = 0; k < 8; ++k) a[k] = (rs_vec){0, 0, 0, 0};
        for (; i + 32 <= N; i += 32)
            for (int k = 0; k < 8; ++k) a[k] += RS_VEC(row + i + 4 * k) * RS_VEC(p + i + 4 * k);
        for (; i + 4 <= N; i += 4) a[0] += RS_VEC(row + i) * RS_VEC(p + i);
        const rs_vec b = ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7]));
        s = (b[0] + b[2]) + (b[1] + b[3]);
#endif
        for (; i < N; ++i) s += row[i] * p[i];
        F[j] = s + Fpc[j];
    }
}

void rs_outputs(int n, int N, const double *restrict phi, const double *restrict phix,
                const double *restrict q, const double *restrict v, double *restrict out)
{
    double *restrict w = out, *restrict x = out + N, *restrict t = out + 2 * (size_t)N;
    int i = 0;
#ifdef RS_HAVE_VEC
    /* 16 nodes at a time: twelve accumulators stay in registers over the modes */
    for (; i + 16 <= N; i += 16) {
        rs_vec W[4], X[4], T[4];
        for (int k = 0; k < 4; ++k) W[k] = X[k] = T[k] = (rs_vec){0, 0, 0, 0};
        for (int j = 0; j < n; ++j) {
            const double *a = phi + (size_t)j * N + i, *b = phix + (size_t)j * N + i;
            const double qj = q[j], vj = v[j];
            for (int k = 0; k < 4; ++k) {
                const rs_vec ak = RS_VEC(a + 4 * k);
                W[k] += qj * ak;
                T[k] += vj * ak;
                X[k] += qj * RS_VEC(b + 4 * k);
            }
        }
        for (int k = 0; k < 4; ++k) {
            *(rs_vec *)(w + i + 4 * k) = W[k];
            *(rs_vec *)(x + i + 4 * k) = X[k];
            *(rs_vec *)(t + i + 4 * k) = T[k];
        }
    }
#endif
    for (; i < N; ++i) {
        double wi = 0.0, xi = 0.0, ti = 0.0;
        for (int j = 0; j < n; ++j) {
            const double a = phi[(size_t)j * N + i];
            wi += q[j] * a;
            ti += v[j] * a;
            xi += q[j] * phix[(size_t)j * N + i];
        }
        w[i] = wi;
        x[i] = xi;
        t[i] = ti;
    }
    memcpy(out + 3 * (size_t)N, q, (size_t)n * sizeof(double));
    memcpy(out + 3 * (size_t)N + n, v, (size_t)n * sizeof(double));
}

/* rs_load into F, rk_step, and on success rs_outputs into out (3N + 2n). */
int rs_step(const rk_model *model, const rk_options *opt, const double *tau, double *F,
            rk_load_fn load, void *load_ctx, double *q, double *v, double *a, double *work,
            rk_report *report, char *msg, size_t msg_len, int n, int N, const double *negT,
            const double *Fpc, const double *p, const double *phi, const double *phix,
            double *out)
{
    rs_load(n, N, negT, Fpc, p, F);
    int st = rk_step(model, opt, tau, F, load, load_ctx, q, v, a, work, report, msg, msg_len);
    if (st == 0) rs_outputs(n, N, phi, phix, q, v, out);
    return st;
}

/* rs_step with the energy-conserving step rk_step_ec. */
int rs_step_ec(const rk_model *model, const rk_options *opt, const double *tau, double *F,
               rk_load_fn load, void *load_ctx, double *q, double *v, double *a, double *work,
               rk_report *report, char *msg, size_t msg_len, int n, int N, const double *negT,
               const double *Fpc, const double *p, const double *phi, const double *phix,
               double *out)
{
    rs_load(n, N, negT, Fpc, p, F);
    int st = rk_step_ec(model, opt, tau, F, load, load_ctx, q, v, a, work, report, msg, msg_len);
    if (st == 0) rs_outputs(n, N, phi, phix, q, v, out);
    return st;
}
