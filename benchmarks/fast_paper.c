/* The fastest C loop written for the closed loop of Section VI on eq. (31): the same algorithm as
 * stewart.kernels.closed_loop (explicit Euler, compensated, third-order feedback, the wind advanced
 * by rotation and recomputed every 4096 steps, the FreeBSD cube root), with eq. (31)'s structure
 * written out: decoupled channels, five gains, three wind terms. No pow, no zero products.
 * Records every `every`-th step into nine caller-provided row-major arrays (none when every = 0).
 * Built by benchmarks/run.py with gcc at -O2 -march=native and -O3 -march=native; GNU C contracts
 * a * b + c into fused multiply-adds by default (-ffp-contract=fast), where it pleases. The engine
 * fuses explicitly (stewart.kernels.fma), not always in the same places, so the two agree to
 * round-off (amplified by the chattering), not to the bit. A third build, -ffp-contract=off, is
 * reported as what the fusions are worth.
 * dense.c repeats the cube root, the observers' update and the recording on purpose: each baseline
 * is one self-contained file, so that a reader can check it whole. */
#include <math.h>
#include <stdint.h>
#include <string.h>

static inline uint64_t bits(double x) { uint64_t u; memcpy(&u, &x, 8); return u; }
static inline double fbits(uint64_t u) { double x; memcpy(&x, &u, 8); return x; }
static inline double cbrt_fb(double x) { /* x >= 0: FreeBSD msun s_cbrt.c, as stewart.kernels.cbrt */
    const double P0 = 1.87595182427177009643, P1 = -1.88497979543377169875, P2 = 1.621429720105354466140,
                 P3 = -0.758397934778766047437, P4 = 0.145996192886612446982;
    uint64_t hx = bits(x) >> 32;
    double t = fbits((((hx * 0xAAAAAAABull) >> 33) + 715094163ull) << 32);
    double r = (t * t) * (t / x);
    t = t * ((P0 + r * (P1 + r * P2)) + ((r * r) * r) * (P3 + r * P4));
    t = fbits((bits(t) + 0x80000000ull) & 0xffffffffc0000000ull);
    double s = t * t;
    r = x / s;
    r = (r - t) / ((t + t) + r);
    t = t + t * r;
    return x == 0.0 ? 0.0 : t;
}
static inline double sgn(double e) { return e > 0 ? 1.0 : (e < 0 ? -1.0 : 0.0); }

/* p: a1 a2 a3, b1 b2 b3 (input coefficients), K01 K13 K21 K23 K25, bp1 bp2 bp3 (B^+ diagonal),
 *    c1 (w_x x1 -> g1), c2 (w_y x5 -> g2), c3 (w_y -> g2), c4 (w_y x3 -> g3),
 *    ks0 ks1 kt0 kt1 kt2 tau, wind offset amp omega phase (one sinusoid, both axes) */
long closed_loop(const double *p, const double *x0, double dt, long nsteps, long every,
                 double *rx, double *ru, double *rg, double *rw, double *rxs, double *rzs, double *rzeq,
                 double *rxt, double *rzt, double *xfinal)
{
    const double a[3] = {p[0], p[1], p[2]}, b[3] = {p[3], p[4], p[5]};
    const double K01 = p[6], K13 = p[7], K21 = p[8], K23 = p[9], K25 = p[10];
    const double bp[3] = {p[11], p[12], p[13]};
    const double c1 = p[14], c2 = p[15], c3 = p[16], c4 = p[17];
    const double ks0 = p[18], ks1 = p[19], kt0 = p[20], kt1 = p[21], kt2 = p[22], gf = dt / p[23];
    const double woff = p[24], wamp = p[25], wom = p[26], wph = p[27];
    const double cd = cos(wom * dt), sd = sin(wom * dt);
    double x[6], xs[6] = {0}, xt[6] = {0}, zs[3] = {0}, zt[3] = {0}, zeq[3], u[3], g[3], y[3], F[3];
    double sn = 0, cs = 1;
    for (int i = 0; i < 6; i++) x[i] = x0[i];
    for (int j = 0; j < 3; j++) { xs[2 * j] = x0[2 * j]; xt[2 * j] = x0[2 * j]; }
    for (long k = 0; k <= nsteps; k++) {
        if ((k & 4095) == 0) { double ph = wom * (k * dt) + wph; sn = sin(ph); cs = cos(ph); }
        double w = woff + wamp * sn;
        double s2 = sn * cd + cs * sd; cs = cs * cd - sn * sd; sn = s2;
        for (int j = 0; j < 3; j++) y[j] = x[2 * j];
        u[0] = K01 * xt[1] - bp[0] * zt[0];
        u[1] = K13 * xt[3] - bp[1] * zt[1];
        u[2] = K21 * xt[1] + K23 * xt[3] + K25 * xt[5] - bp[2] * zt[2];
        g[0] = (c1 * x[0]) * w;
        g[1] = (c2 * x[4]) * w + c3 * w;
        g[2] = (c4 * x[2]) * w;
        for (int j = 0; j < 3; j++) zeq[j] = ks1 * sgn(y[j] - xs[2 * j]);
        if (every && k % every == 0) {
            long r = k / every;
            for (int i = 0; i < 6; i++) { rx[6 * r + i] = x[i]; rxs[6 * r + i] = xs[i]; rxt[6 * r + i] = xt[i]; }
            for (int j = 0; j < 3; j++) {
                ru[3 * r + j] = u[j]; rg[3 * r + j] = g[j]; rzs[3 * r + j] = zs[j]; rzeq[3 * r + j] = zeq[j];
                rzt[3 * r + j] = zt[j];
            }
            rw[2 * r] = w; rw[2 * r + 1] = w;
        }
        if (k == nsteps) break;
        for (int j = 0; j < 3; j++) {
            double dxv = g[j] + a[j] * x[2 * j] + b[j] * u[j];
            x[2 * j] += dt * x[2 * j + 1];
            x[2 * j + 1] += dt * dxv;
            F[j] = a[j] * y[j] + b[j] * u[j];
        }
        for (int j = 0; j < 3; j++) zs[j] += gf * (zeq[j] - zs[j]);
        for (int j = 0; j < 3; j++) {
            int q = 2 * j;
            double es = y[j] - xs[q], et = y[j] - xt[q], ss = sgn(es), st = sgn(et), r = cbrt_fb(fabs(et));
            xs[q] += dt * (xs[q + 1] + ks0 * ss * sqrt(fabs(es)));
            xs[q + 1] += dt * (F[j] + zeq[j]);
            xt[q] += dt * (xt[q + 1] + kt0 * st * (r * r));
            xt[q + 1] += dt * (F[j] + kt1 * st * r + zt[j]);
            zt[j] += dt * kt2 * st;
        }
        for (int i = 0; i < 6; i++)
            if (!(fabs(x[i]) <= 1e6 && fabs(xs[i]) <= 1e6 && fabs(xt[i]) <= 1e6)) return k + 1;
    }
    for (int i = 0; i < 6; i++) xfinal[i] = x[i];
    return 0;
}
