/* fast_paper.c's closed loop for LANES runs at once: one vector register per state coordinate
 * (LANES = 8 on a CPU with AVX-512, 4 with AVX2: the register's width; -DLANES=4 selects it).
 *
 * The same work as fast_paper.c (eq. (31), explicit Euler, compensated, third-order feedback, the
 * wind advanced by rotation and recomputed every 4096 steps, the FreeBSD cube root), vectorized across
 * runs: every state coordinate of the LANES runs is one GNU C vector of LANES doubles, a local that lives
 * in a register across the whole time loop (21 state vectors, the gains broadcast once; AVX2 has 16
 * registers, so there some of them spill, as they would in anyone's AVX2 code of this loop). The operations of
 * each lane are fast_paper.c's, in its order, so with the same contraction (-ffp-contract=off for both)
 * each lane gives fast_paper.c's numbers to the bit (benchmarks/run.py checks it); nothing is stored
 * to memory inside the loop but a lane's divergence step.
 *
 * The wind is Section VI's, the same for every run (one rotation, shared by the lanes). A lane that
 * diverges (|x| > 1e6 or not finite in the plant or either observer) records k + 1, as fast_paper.c
 * returns it, and is carried along; the loop ends when all have diverged or at nsteps.
 *
 * closed_loop_metrics is the same loop with the work simulate_ensemble does beside it: the metrics of
 * stewart._engine.phases.track_observer for both observers and channels, at every step (the last step with
 * |velocity error| > tol, the peak |x| or |xhat|) and in the window klo <= k <= khi (the largest velocity,
 * position and identification errors, the sum of squared identification errors), accumulated in vectors.
 * Built by benchmarks/run.py with gcc -O3 -march=native (and -mprefer-vector-width=512 for 8 lanes). */
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <immintrin.h>

#ifndef LANES
#define LANES 8
#endif
#if LANES != 8 && LANES != 4
#error "LANES must be 8 (AVX-512) or 4 (AVX2)"
#endif
typedef double vd __attribute__((vector_size(8 * LANES)));
typedef int64_t vl __attribute__((vector_size(8 * LANES)));
typedef uint64_t vu __attribute__((vector_size(8 * LANES)));

static inline vd bcast(double a) { vd v; for (int l = 0; l < LANES; l++) v[l] = a; return v; }
static inline vd vabs(vd x) { return (vd)((vu)x & 0x7fffffffffffffffull); }
#if LANES == 8
static inline vd vsqrt(vd x) { return (vd)_mm512_sqrt_pd((__m512d)x); }
#else
static inline vd vsqrt(vd x) { return (vd)_mm256_sqrt_pd((__m256d)x); }
#endif
/* 1.0, -1.0 or 0.0 (also for NaN), as fast_paper.c's sgn */
static inline vd vsgn(vd e) {
    vu one = (vu)bcast(1.0);
    return (vd)(one & (vu)(e > 0.0)) - (vd)(one & (vu)(e < 0.0));
}
static inline vd vcbrt(vd x) { /* x >= 0: FreeBSD msun s_cbrt.c, lane by lane as fast_paper.c's cbrt_fb */
    const vd P0 = bcast(1.87595182427177009643), P1 = bcast(-1.88497979543377169875),
             P2 = bcast(1.621429720105354466140), P3 = bcast(-0.758397934778766047437),
             P4 = bcast(0.145996192886612446982);
    vu hx = (vu)x >> 32;
    vd t = (vd)((((hx * 0xAAAAAAABull) >> 33) + 715094163ull) << 32);
    vd r = (t * t) * (t / x);
    t = t * ((P0 + r * (P1 + r * P2)) + ((r * r) * r) * (P3 + r * P4));
    t = (vd)(((vu)t + 0x80000000ull) & 0xffffffffc0000000ull);
    vd s = t * t;
    r = x / s;
    r = (r - t) / ((t + t) + r);
    t = t + t * r;
    return (vd)((vu)t & ~(vu)(x == 0.0));
}

static inline vd vsel(vl m, vd a, vd b) { return (vd)((m & (vl)a) | (~m & (vl)b)); }
static inline vd vmax(vd a, vd b) { return vsel(a > b, a, b); }

/* the metrics, as stewart._engine.layout orders them: MET_FIELDS x (observer, channel) x lanes */
enum { MET_LAST_BAD, MET_PEAK, MET_VEL, MET_POS, MET_ID, MET_ID_SQ, NMET };

/* p: as fast_paper.c. x0: (LANES, 6) row-major. diverged: (LANES,), 0 or the step + 1 at which the lane
 * diverged. xfinal: (LANES, 6), each lane's state at the end (garbage for a diverged lane).
 * Returns the number of lanes that diverged. */
static inline __attribute__((always_inline)) long
loop(const double *p, const double *x0, double dt, long nsteps, long *diverged, double *xfinal,
     const int track, long klo, long khi, double tol, double *M)
{
    const vd a0 = bcast(p[0]), a1 = bcast(p[1]), a2 = bcast(p[2]), b0 = bcast(p[3]), b1 = bcast(p[4]), b2 = bcast(p[5]);
    const vd K01 = bcast(p[6]), K13 = bcast(p[7]), K21 = bcast(p[8]), K23 = bcast(p[9]), K25 = bcast(p[10]);
    const vd bp0 = bcast(p[11]), bp1 = bcast(p[12]), bp2 = bcast(p[13]);
    const vd c1 = bcast(p[14]), c2 = bcast(p[15]), c3 = bcast(p[16]), c4 = bcast(p[17]);
    const vd ks0 = bcast(p[18]), ks1 = bcast(p[19]), kt0 = bcast(p[20]), kt1 = bcast(p[21]), kt2 = bcast(p[22]);
    const vd gf = bcast(dt / p[23]), vdt = bcast(dt), big = bcast(1e6);
    const double woff = p[24], wamp = p[25], wom = p[26], wph = p[27];
    const double cd = cos(wom * dt), sd = sin(wom * dt);
    vd x[6], xs[6], xt[6], zs[3], zt[3];
    for (int i = 0; i < 6; i++)
        for (int l = 0; l < LANES; l++) x[i][l] = x0[6 * l + i];
    for (int i = 0; i < 6; i++) { xs[i] = (i % 2) ? bcast(0.0) : x[i]; xt[i] = xs[i]; }
    for (int j = 0; j < 3; j++) { zs[j] = bcast(0.0); zt[j] = bcast(0.0); }
    vl alive = (vl)bcast(0.0) == 0;  /* all ones */
    long n_diverged = 0;
    double sn = 0, cs = 1;
    for (int l = 0; l < LANES; l++) diverged[l] = 0;
    const vd vtol = bcast(tol);
    vd acc[NMET][6];
    for (int m = 0; m < NMET; m++)
        for (int q = 0; q < 6; q++) acc[m][q] = bcast(m == MET_LAST_BAD ? -1.0 : 0.0);
    for (long k = 0; k <= nsteps; k++) {
        if ((k & 4095) == 0) { double ph = wom * (k * dt) + wph; sn = sin(ph); cs = cos(ph); }
        const vd w = bcast(woff + wamp * sn);
        double s2 = sn * cd + cs * sd; cs = cs * cd - sn * sd; sn = s2;
        const vd y0 = x[0], y1 = x[2], y2 = x[4];
        const vd u0 = K01 * xt[1] - bp0 * zt[0];
        const vd u1 = K13 * xt[3] - bp1 * zt[1];
        const vd u2 = K21 * xt[1] + K23 * xt[3] + K25 * xt[5] - bp2 * zt[2];
        const vd g0 = (c1 * x[0]) * w, g1 = (c2 * x[4]) * w + c3 * w, g2 = (c4 * x[2]) * w;
        const vd zeq0 = ks1 * vsgn(y0 - xs[0]), zeq1 = ks1 * vsgn(y1 - xs[2]), zeq2 = ks1 * vsgn(y2 - xs[4]);
        if (track) {  /* track_observer for observers o = 0 (second order), 1 (third), channels j */
            const vd gv[3] = {g0, g1, g2}, vk = bcast((double)k);
            const int inwin = klo <= k && k <= khi;
            for (int o = 0; o < 2; o++)
                for (int j = 0; j < 3; j++) {
                    const vd *xh = o ? xt : xs, zh = o ? zt[j] : zs[j];
                    const int q = 3 * o + j;
                    const vd ev = vabs(x[2 * j + 1] - xh[2 * j + 1]);
                    acc[MET_LAST_BAD][q] = vsel(ev <= vtol, acc[MET_LAST_BAD][q], vk);
                    acc[MET_PEAK][q] = vmax(vmax(vmax(vmax(acc[MET_PEAK][q], vabs(x[2 * j])), vabs(x[2 * j + 1])),
                                                 vabs(xh[2 * j])), vabs(xh[2 * j + 1]));
                    if (inwin) {
                        const vd ep = vabs(x[2 * j] - xh[2 * j]), ez = vabs(gv[j] - zh);
                        acc[MET_VEL][q] = vmax(acc[MET_VEL][q], ev);
                        acc[MET_POS][q] = vmax(acc[MET_POS][q], ep);
                        acc[MET_ID][q] = vmax(acc[MET_ID][q], ez);
                        acc[MET_ID_SQ][q] += ez * ez;
                    }
                }
        }
        if (k == nsteps) break;
        const vd y[3] = {y0, y1, y2}, u[3] = {u0, u1, u2}, g[3] = {g0, g1, g2}, zeq[3] = {zeq0, zeq1, zeq2};
        const vd a[3] = {a0, a1, a2}, b[3] = {b0, b1, b2};
        vd F[3];
        for (int j = 0; j < 3; j++) {
            vd dxv = g[j] + a[j] * x[2 * j] + b[j] * u[j];
            x[2 * j] += vdt * x[2 * j + 1];
            x[2 * j + 1] += vdt * dxv;
            F[j] = a[j] * y[j] + b[j] * u[j];
        }
        for (int j = 0; j < 3; j++) zs[j] += gf * (zeq[j] - zs[j]);
        for (int j = 0; j < 3; j++) {
            int q = 2 * j;
            vd es = y[j] - xs[q], et = y[j] - xt[q], ss = vsgn(es), st = vsgn(et), r = vcbrt(vabs(et));
            xs[q] += vdt * (xs[q + 1] + ks0 * ss * vsqrt(vabs(es)));
            xs[q + 1] += vdt * (F[j] + zeq[j]);
            xt[q] += vdt * (xt[q + 1] + kt0 * st * (r * r));
            xt[q + 1] += vdt * (F[j] + kt1 * st * r + zt[j]);
            zt[j] += vdt * kt2 * st;
        }
        vl ok = alive;
        for (int i = 0; i < 6; i++) ok &= (vabs(x[i]) <= big) & (vabs(xs[i]) <= big) & (vabs(xt[i]) <= big);
        vl gone = alive & ~ok;
        uint64_t any = 0;
        for (int l = 0; l < LANES; l++) any |= (uint64_t)gone[l];
        if (any) {  /* rare: at most LANES times per call */
            for (int l = 0; l < LANES; l++)
                if (gone[l]) { diverged[l] = k + 1; n_diverged++; }
            alive &= ok;
            if (n_diverged == LANES) break;
        }
    }
    for (int i = 0; i < 6; i++)
        for (int l = 0; l < LANES; l++) xfinal[6 * l + i] = x[i][l];
    if (track)
        for (int m = 0; m < NMET; m++)
            for (int q = 0; q < 6; q++)
                for (int l = 0; l < LANES; l++) M[(m * 6 + q) * LANES + l] = acc[m][q][l];
    return n_diverged;
}

long closed_loop(const double *p, const double *x0, double dt, long nsteps, long *diverged, double *xfinal)
{
    return loop(p, x0, dt, nsteps, diverged, xfinal, 0, 0, -1, 0.0, 0);
}

/* M: (NMET, 6, LANES), the metrics of each lane (garbage for a diverged lane). */
long closed_loop_metrics(const double *p, const double *x0, double dt, long nsteps, long *diverged, double *xfinal,
                         long klo, long khi, double tol, double *M)
{
    return loop(p, x0, dt, nsteps, diverged, xfinal, 1, klo, khi, tol, M);
}
