/* C loop of the same closed loop with every matrix dense: what the derived (coupled) model needs in
 * general. The same algorithm as stewart.kernels.closed_loop (explicit Euler, compensated,
 * third-order feedback, rotation wind, FreeBSD cube root), no pow; A (6x6), B (6x3), Gw (6x2),
 * Gwx (2x6x6), K (3x6), Bp (3x3) as full row-major arrays. Records as fast_paper.c.
 * The cube root, the observers' update and the recording are written out again in fast_paper.c on
 * purpose: each baseline is one self-contained file, so that a reader can check it whole. */
#include <math.h>
#include <stdint.h>
#include <string.h>

static inline uint64_t bits(double x) { uint64_t u; memcpy(&u, &x, 8); return u; }
static inline double fbits(uint64_t u) { double x; memcpy(&x, &u, 8); return x; }
static inline double cbrt_fb(double x) {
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

/* s: ks0 ks1 kt0 kt1 kt2 tau, wind offset amp omega phase (one sinusoid, both axes) */
long closed_loop(const double *A, const double *B, const double *Gw, const double *Gwx, const double *K,
                 const double *Bp, const double *s, const double *x0, double dt, long nsteps, long every,
                 double *rx, double *ru, double *rg, double *rw, double *rxs, double *rzs, double *rzeq,
                 double *rxt, double *rzt, double *xfinal)
{
    const double ks0 = s[0], ks1 = s[1], kt0 = s[2], kt1 = s[3], kt2 = s[4], gf = dt / s[5];
    const double woff = s[6], wamp = s[7], wom = s[8], wph = s[9];
    const double cd = cos(wom * dt), sd = sin(wom * dt);
    double x[6], xs[6] = {0}, xt[6] = {0}, zs[3] = {0}, zt[3] = {0}, zeq[3], u[3], g[6], dx[6], y[3];
    double Fs[3], Ft[3], sn = 0, cs = 1;
    for (int i = 0; i < 6; i++) x[i] = x0[i];
    for (int j = 0; j < 3; j++) { xs[2 * j] = x0[2 * j]; xt[2 * j] = x0[2 * j]; }
    for (long k = 0; k <= nsteps; k++) {
        if ((k & 4095) == 0) { double ph = wom * (k * dt) + wph; sn = sin(ph); cs = cos(ph); }
        double w = woff + wamp * sn;
        double s2 = sn * cd + cs * sd; cs = cs * cd - sn * sd; sn = s2;
        for (int j = 0; j < 3; j++) y[j] = x[2 * j];
        for (int i = 0; i < 3; i++) {
            double acc = 0.0;
            for (int c = 0; c < 6; c++) acc += K[6 * i + c] * xt[c];
            for (int c = 0; c < 3; c++) acc -= Bp[3 * i + c] * zt[c];
            u[i] = acc;
        }
        for (int i = 0; i < 6; i++) {
            double acc = Gw[2 * i] * w + Gw[2 * i + 1] * w, a0 = 0.0, a1 = 0.0;
            for (int c = 0; c < 6; c++) { a0 += Gwx[6 * i + c] * x[c]; a1 += Gwx[36 + 6 * i + c] * x[c]; }
            g[i] = acc + a0 * w + a1 * w;
            double d = g[i];
            for (int c = 0; c < 6; c++) d += A[6 * i + c] * x[c];
            for (int c = 0; c < 3; c++) d += B[3 * i + c] * u[c];
            dx[i] = d;
        }
        for (int j = 0; j < 3; j++) zeq[j] = ks1 * sgn(y[j] - xs[2 * j]);
        if (every && k % every == 0) {
            long r = k / every;
            for (int i = 0; i < 6; i++) { rx[6 * r + i] = x[i]; rxs[6 * r + i] = xs[i]; rxt[6 * r + i] = xt[i]; }
            for (int j = 0; j < 3; j++) {
                ru[3 * r + j] = u[j]; rg[3 * r + j] = g[2 * j + 1]; rzs[3 * r + j] = zs[j];
                rzeq[3 * r + j] = zeq[j]; rzt[3 * r + j] = zt[j];
            }
            rw[2 * r] = w; rw[2 * r + 1] = w;
        }
        if (k == nsteps) break;
        for (int i = 0; i < 6; i++) x[i] += dt * dx[i];
        for (int j = 0; j < 3; j++) {
            int v = 2 * j + 1;
            double f = 0.0, fs = 0.0, ft = 0.0;
            for (int c = 0; c < 3; c++) {
                f += A[6 * v + 2 * c] * y[c] + B[3 * v + c] * u[c];
                fs += A[6 * v + 2 * c + 1] * xs[2 * c + 1];
                ft += A[6 * v + 2 * c + 1] * xt[2 * c + 1];
            }
            Fs[j] = f + fs; Ft[j] = f + ft;
        }
        for (int j = 0; j < 3; j++) zs[j] += gf * (zeq[j] - zs[j]);
        for (int j = 0; j < 3; j++) {
            int q = 2 * j;
            double es = y[j] - xs[q], et = y[j] - xt[q], ss = sgn(es), st = sgn(et), r = cbrt_fb(fabs(et));
            xs[q] += dt * (xs[q + 1] + ks0 * ss * sqrt(fabs(es)));
            xs[q + 1] += dt * (Fs[j] + zeq[j]);
            xt[q] += dt * (xt[q + 1] + kt0 * st * (r * r));
            xt[q + 1] += dt * (Ft[j] + kt1 * st * r + zt[j]);
            zt[j] += dt * kt2 * st;
        }
        for (int i = 0; i < 6; i++)
            if (!(fabs(x[i]) <= 1e6 && fabs(xs[i]) <= 1e6 && fabs(xt[i]) <= 1e6)) return k + 1;
    }
    for (int i = 0; i < 6; i++) xfinal[i] = x[i];
    return 0;
}
