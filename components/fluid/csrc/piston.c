/*
 * Piston-theory pressure on N nodes in one pass (components/fluid/piston.py):
 *
 *   v_n = U w' + w_t,   p = p_l + v_n (A1 + v_n (A2 + v_n A3))   (order 3)
 *                       p = p_l + v_n (A1 + v_n A2)              (order 2)
 *                       p = p_l + v_n A1                         (order 1)
 *
 * The operations, one rounding each and in numpy's order (no contraction:
 * this file is compiled with -std=c99 and no fp-contract), so the result is
 * bit for bit the vectorized numpy evaluation of the same formula.
 * Returns the number of values that are not finite and > 0 (NaN compares
 * false), so the caller needs no second pass to check them.
 * pt_pressure_batch does the same row by row for an ensemble (B, N).
 * Compiled on first use by components.structure.kernel.compiled_library.
 */
#include <float.h>
#include <stddef.h>

#if defined(__clang__)
#pragma clang fp contract(off)
#endif

int pt_pressure(int order, int N, const double *restrict U, const double *restrict A1,
                 const double *restrict A2, const double *restrict A3,
                 const double *restrict pl, const double *restrict dwdx,
                 const double *restrict dwdt, double *restrict p)
{
    int i, bad = 0;
    if (order == 1) {
        for (i = 0; i < N; ++i) {
            const double vn = U[i] * dwdx[i] + dwdt[i];
            p[i] = vn * A1[i] + pl[i];
            bad += !((p[i] > 0.0) & (p[i] <= DBL_MAX));
        }
    } else if (order == 2) {
        for (i = 0; i < N; ++i) {
            const double vn = U[i] * dwdx[i] + dwdt[i];
            p[i] = (vn * A2[i] + A1[i]) * vn + pl[i];
            bad += !((p[i] > 0.0) & (p[i] <= DBL_MAX));
        }
    } else {
        for (i = 0; i < N; ++i) {
            const double vn = U[i] * dwdx[i] + dwdt[i];
            p[i] = ((vn * A3[i] + A2[i]) * vn + A1[i]) * vn + pl[i];
            bad += !((p[i] > 0.0) & (p[i] <= DBL_MAX));
        }
    }
    return bad;
}

/* pt_pressure on B stacked rows of N nodes (an ensemble, row-major (B, N)):
 * each row exactly as pt_pressure evaluates it, one call for the ensemble. */
int pt_pressure_batch(int order, int B, int N, const double *restrict U,
                      const double *restrict A1, const double *restrict A2,
                      const double *restrict A3, const double *restrict pl,
                      const double *restrict dwdx, const double *restrict dwdt,
                      double *restrict p)
{
    int b, bad = 0;
    for (b = 0; b < B; ++b) {
        const size_t o = (size_t)b * (size_t)N;
        bad += pt_pressure(order, N, U, A1, A2, A3, pl, dwdx + o, dwdt + o, p + o);
    }
    return bad;
}
