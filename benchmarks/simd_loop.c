/*
 * SIMD C reference for the benchmark suite (benchmarks/simd_loop.py drives it).
 *
 * The same equations as c_reference/euler_loop.c (Euler–Maruyama, N agents, ONE scalar Brownian
 * increment per path-step shared by all agents, the "unified" protocol or the "undirected" one),
 * written the way a C programmer vectorises a Monte Carlo loop: LANES = 16 paths in lockstep,
 * structure of arrays (every state component is a row of 16 lanes), the lane loop innermost so
 * that gcc turns every loop body into AVX-512/AVX2 instructions, and the normals drawn 16 at a
 * time with glibc's vector log/cos/sin (libmvec, used by gcc under -ffast-math):
 *
 *   gcc -O3 -march=native -ffast-math -std=c11 --param max-completely-peel-times=8 \
 *       -o simd_loop simd_loop.c -lm
 *
 * The --param: gcc completely unrolls loops of up to 16 iterations before its loop vectoriser
 * runs, and the basic-block vectoriser it then leaves them to gives up on most of these bodies
 * (gcc 12: 5.5e7 path-steps/s with the param, 3.3e7 without). With at most 8 complete peels the
 * 16-lane loops reach the loop vectoriser, the small n = 2 loops are still unrolled.
 * `-fopt-info-vec-optimized` lists the vectorised loops (benchmarks/simd_loop.py records them).
 *
 * Normals: per path the same xoshiro256++ stream (splitmix64 keyed by (seed, path)) and the same
 * Box–Muller as euler_loop.c (cos half first, the sin half for the next step), so each path sees
 * the same uniforms as in the plain C loop; libmvec's log/cos/sin differ from libm's by a few ulp.
 *
 * Zero entries of the Laplacian are skipped (a dense Laplacian of the 6-agent graphs is mostly
 * zeros). -ffast-math lets gcc contract and reorder the small sums: on identical increments the
 * final states agree with the plain C loop to ~1e-15 relative, not bit for bit.
 *
 * Modes (same arguments, input file and output keys as euler_loop.c):
 *   simd_loop run  N_PATHS N_STEPS DT SEED [PROTOCOL GAMMA]   built-in paper model, own normals
 *   simd_loop file IN.bin OUT.bin                             given increments (euler_loop.c's
 *                                                             IN.bin / OUT.bin layout)
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define LANES 16
#define ALIGN 64

/* ------------------------------------------------------------------ random numbers */

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t splitmix64(uint64_t *s) {
    uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

/* xoshiro256++ states of the 16 lanes, one row per state word. */
typedef struct {
    _Alignas(ALIGN) uint64_t s0[LANES];
    _Alignas(ALIGN) uint64_t s1[LANES];
    _Alignas(ALIGN) uint64_t s2[LANES];
    _Alignas(ALIGN) uint64_t s3[LANES];
} rng16_t;

/* Lane l follows path first + l: the stream euler_loop.c gives that path. */
static void rng16_seed(rng16_t *r, uint64_t seed, uint64_t first) {
    for (int l = 0; l < LANES; ++l) {
        uint64_t sm = seed ^ (0xD1B54A32D192ED03ULL * (first + (uint64_t)l + 1));
        r->s0[l] = splitmix64(&sm);
        r->s1[l] = splitmix64(&sm);
        r->s2[l] = splitmix64(&sm);
        r->s3[l] = splitmix64(&sm);
    }
}

static inline void xoshiro16(rng16_t *restrict r, uint64_t *restrict out) {
    for (int l = 0; l < LANES; ++l) {
        uint64_t a = r->s0[l], b = r->s1[l], c = r->s2[l], d = r->s3[l];
        out[l] = rotl(a + d, 23) + a;
        uint64_t t = b << 17;
        c ^= a;
        d ^= b;
        b ^= c;
        a ^= d;
        c ^= t;
        d = rotl(d, 45);
        r->s0[l] = a;
        r->s1[l] = b;
        r->s2[l] = c;
        r->s3[l] = d;
    }
}

/* Two standard normals per lane (Box–Muller, both halves): z0 for this step, z1 for the next. */
static inline void normals16(rng16_t *restrict r, double *restrict z0, double *restrict z1) {
    _Alignas(ALIGN) uint64_t a[LANES], b[LANES];
    _Alignas(ALIGN) double rad[LANES], ang[LANES];
    xoshiro16(r, a);
    xoshiro16(r, b);
    const double two_pi = 6.283185307179586476925286766559;
    for (int l = 0; l < LANES; ++l) {
        double u1 = ((double)(int64_t)(a[l] >> 11) + 1.0) * 0x1.0p-53; /* (0, 1] */
        double u2 = (double)(int64_t)(b[l] >> 11) * 0x1.0p-53;         /* [0, 1) */
        rad[l] = sqrt(-2.0 * log(u1));
        ang[l] = two_pi * u2;
    }
    /* cos and sin in separate loops: in one loop gcc fuses them into sincos, which has no
     * vector variant. */
    for (int l = 0; l < LANES; ++l) z0[l] = rad[l] * cos(ang[l]);
    for (int l = 0; l < LANES; ++l) z1[l] = rad[l] * sin(ang[l]);
}

/* ------------------------------------------------------------------ model */

enum { PROTOCOL_UNIFIED = 0, PROTOCOL_UNDIRECTED = 1 };

typedef struct {
    int N, n, m, protocol;
    double gamma, mu, k1, k2;
    const double *A, *B, *C, *P, *K, *G; /* row-major; G = Gamma */
    const double *L;                     /* N x N Laplacian */
} model_t;

/* Per-block work rows, LANES doubles each: xi (N*n), u (N*m), xn (N*n). */
typedef struct {
    double *xi, *u, *xn;
} work_t;

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double cpu_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double *rows(size_t n_rows) {
    size_t bytes = sizeof(double) * LANES * (n_rows ? n_rows : 1);
    double *p = aligned_alloc(ALIGN, bytes);
    if (!p) {
        fprintf(stderr, "simd_loop: out of memory\n");
        exit(2);
    }
    memset(p, 0, bytes);
    return p;
}

#define ROW(a, r) ((double *)__builtin_assume_aligned((a) + (size_t)(r) * LANES, ALIGN))

/* xi = L x for the 16 lanes (zero entries of L skipped). */
static inline void disagreement16(const model_t *M, int n, const double *x, double *xi) {
    const int N = M->N;
    for (int i = 0; i < N; ++i) {
        for (int k = 0; k < n; ++k) {
            double *restrict o = ROW(xi, i * n + k);
            for (int l = 0; l < LANES; ++l) o[l] = 0.0;
            for (int j = 0; j < N; ++j) {
                const double lij = M->L[i * N + j];
                if (lij == 0.0) continue;
                const double *restrict xj = ROW(x, j * n + k);
                for (int l = 0; l < LANES; ++l) o[l] += lij * xj[l];
            }
        }
    }
}

/* One Euler–Maruyama step of 16 paths in place; n, m constant after inlining. */
static inline void em_step16(const model_t *M, int n, int m, double *restrict x,
                             double *restrict c, double h, double egt,
                             const double *restrict dW, work_t *w) {
    const int N = M->N;
    const double k1 = M->k1, k2 = M->k2, mu = M->mu, he = h * egt;
    disagreement16(M, n, x, w->xi);
    for (int i = 0; i < N; ++i) {
        _Alignas(ALIGN) double sigma[LANES], q[LANES], g[LANES];
        for (int l = 0; l < LANES; ++l) sigma[l] = q[l] = 0.0;
        for (int k = 0; k < n; ++k) {
            const double *restrict xk = ROW(w->xi, i * n + k);
            for (int j = 0; j < n; ++j) {
                const double *restrict xj = ROW(w->xi, i * n + j);
                const double p = M->P[k * n + j], gg = M->G[k * n + j];
                for (int l = 0; l < LANES; ++l) {
                    double t = xk[l] * xj[l];
                    sigma[l] += p * t;
                    q[l] += gg * t;
                }
            }
        }
        double *restrict ci = ROW(c, i);
        if (M->protocol == PROTOCOL_UNDIRECTED) {
            for (int l = 0; l < LANES; ++l) g[l] = ci[l];
        } else if (mu == 1.0) {
            for (int l = 0; l < LANES; ++l) g[l] = k1 * (k2 * ci[l] + sigma[l]); /* c k1 (k2 + s/c) */
        } else {
            for (int l = 0; l < LANES; ++l) g[l] = ci[l] * k1 * pow(k2 + sigma[l] / ci[l], mu);
        }
        for (int r = 0; r < m; ++r) {
            double *restrict ur = ROW(w->u, i * m + r);
            for (int l = 0; l < LANES; ++l) ur[l] = 0.0;
            for (int k = 0; k < n; ++k) {
                const double kk = M->K[r * n + k];
                const double *restrict xk = ROW(w->xi, i * n + k);
                for (int l = 0; l < LANES; ++l) ur[l] += kk * xk[l];
            }
            for (int l = 0; l < LANES; ++l) ur[l] *= g[l];
        }
        for (int l = 0; l < LANES; ++l) ci[l] += he * q[l];
    }
    for (int i = 0; i < N; ++i) {
        for (int k = 0; k < n; ++k) {
            _Alignas(ALIGN) double drift[LANES], diff[LANES];
            for (int l = 0; l < LANES; ++l) drift[l] = diff[l] = 0.0;
            for (int j = 0; j < n; ++j) {
                const double a = M->A[k * n + j], cc = M->C[k * n + j];
                const double *restrict xj = ROW(x, i * n + j);
                for (int l = 0; l < LANES; ++l) {
                    drift[l] += a * xj[l];
                    diff[l] += cc * xj[l];
                }
            }
            for (int r = 0; r < m; ++r) {
                const double b = M->B[k * m + r];
                const double *restrict ur = ROW(w->u, i * m + r);
                for (int l = 0; l < LANES; ++l) drift[l] += b * ur[l];
            }
            const double *restrict xk = ROW(x, i * n + k);
            double *restrict o = ROW(w->xn, i * n + k);
            for (int l = 0; l < LANES; ++l) o[l] = xk[l] + drift[l] * h + diff[l] * dW[l];
        }
    }
    memcpy(x, w->xn, sizeof(double) * LANES * (size_t)(N * n));
}

static inline double egt_of(const model_t *M, long s, double h) {
    return M->gamma == 0.0 ? 1.0 : exp(M->gamma * (double)s * h);
}

/* A block of 16 paths with its own normals (run mode); n, m constant after inlining. */
static inline void block_rng(const model_t *M, int n, int m, double *x, double *c, long n_steps,
                             double h, rng16_t *r, work_t *w) {
    const double sqh = sqrt(h);
    _Alignas(ALIGN) double z0[LANES], z1[LANES];
    for (long s = 0; s < n_steps; s += 2) {
        normals16(r, z0, z1);
        for (int l = 0; l < LANES; ++l) {
            z0[l] *= sqh;
            z1[l] *= sqh;
        }
        em_step16(M, n, m, x, c, h, egt_of(M, s, h), z0, w);
        if (s + 1 < n_steps) em_step16(M, n, m, x, c, h, egt_of(M, s + 1, h), z1, w);
    }
}

static void block_rng_21(const model_t *M, double *x, double *c, long n_steps, double h,
                         rng16_t *r, work_t *w) {
    block_rng(M, 2, 1, x, c, n_steps, h, r, w);
}

/* A block with given increments dW[s][l] (file mode). */
static inline void block_dw(const model_t *M, int n, int m, double *x, double *c, long n_steps,
                            double h, const double *dW, work_t *w) {
    for (long s = 0; s < n_steps; ++s)
        em_step16(M, n, m, x, c, h, egt_of(M, s, h), ROW(dW, s), w);
}

static void laplacian(int N, const double *W, double *L) {
    for (int i = 0; i < N; ++i) {
        double deg = 0.0;
        for (int j = 0; j < N; ++j) deg += W[i * N + j];
        for (int j = 0; j < N; ++j) L[i * N + j] = -W[i * N + j];
        L[i * N + i] += deg;
    }
}

static void work_alloc(work_t *w, int N, int n, int m) {
    w->xi = rows((size_t)(N * n));
    w->u = rows((size_t)(N * m));
    w->xn = rows((size_t)(N * n));
}

/* Finite test on the bits (-ffast-math lets the compiler assume isfinite() is always true). */
static int finite_bits(double v) {
    uint64_t u;
    memcpy(&u, &v, sizeof u);
    return ((u >> 52) & 0x7FF) != 0x7FF;
}

/* ------------------------------------------------------------------ run mode */

/* The paper model of euler_loop.c (Section 5; P from engine.solve_sare). */
static const double PAPER_A[4] = {-0.5, 0.1, 0.0, -20.0};
static const double PAPER_B[2] = {0.0, 1.0};
static const double PAPER_C[4] = {0.0, 0.0, 0.0, 6.5};
static const double PAPER_P[4] = {0.999981309787869, 0.004323217798236041,
                                   0.004323217798236041, 2.6304865139082616};
static const double PAPER_W[36] = {
    0, 0, 1, 0, 0, 0,
    1, 0, 0, 0, 0, 0,
    0, 1, 0, 0, 0, 0,
    1, 0, 0, 0, 0, 0,
    0, 1, 0, 1, 0, 0,
    0, 0, 1, 0, 1, 0,
};
static const double PAPER_W_UNDIRECTED[36] = {
    0, 1, 0, 1, 0, 1,
    1, 0, 1, 0, 0, 0,
    0, 1, 0, 1, 0, 0,
    1, 0, 1, 0, 1, 0,
    0, 0, 0, 1, 0, 1,
    1, 0, 0, 0, 1, 0,
};
static const double PAPER_X0[12] = {-1.4649, -0.3628, -0.0835, 1.4149, 0.5756, -1.5533,
                                    0.1085,  -0.7981, -0.2167, -0.0113, 1.0889, -1.7392};

static int run_mode(long n_paths, long n_steps, double h, uint64_t seed, int protocol,
                    double gamma) {
    const int N = 6, n = 2, m = 1;
    double K[2], G[4], L[36];
    for (int k = 0; k < n; ++k) K[k] = -PAPER_P[1 * n + k];
    for (int k = 0; k < n; ++k)
        for (int l = 0; l < n; ++l) G[k * n + l] = PAPER_P[k * n + 1] * PAPER_P[1 * n + l];
    laplacian(N, protocol == PROTOCOL_UNDIRECTED ? PAPER_W_UNDIRECTED : PAPER_W, L);
    model_t M = {N, n, m, protocol, gamma, 1.0, 1.0, 1.0,
                 PAPER_A, PAPER_B, PAPER_C, PAPER_P, K, G, L};
    work_t w;
    work_alloc(&w, N, n, m);
    double *x = rows((size_t)(N * n)), *c = rows((size_t)N);
    double sum_xi2 = 0.0, sum_log_xi2 = 0.0, sum_c = 0.0;
    long n_bad = 0;
    rng16_t r;

    double t0 = now_s(), c0 = cpu_s();
    for (long first = 0; first < n_paths; first += LANES) {
        for (int k = 0; k < N * n; ++k)
            for (int l = 0; l < LANES; ++l) x[k * LANES + l] = PAPER_X0[k];
        for (int l = 0; l < N * LANES; ++l) c[l] = 1.0;
        rng16_seed(&r, seed, (uint64_t)first);
        block_rng_21(&M, x, c, n_steps, h, &r, &w);
        disagreement16(&M, n, x, w.xi);
        const int lanes = n_paths - first < LANES ? (int)(n_paths - first) : LANES;
        for (int l = 0; l < lanes; ++l) {
            double xi2 = 0.0, cm = 0.0;
            for (int k = 0; k < N * n; ++k) xi2 += w.xi[k * LANES + l] * w.xi[k * LANES + l];
            for (int i = 0; i < N; ++i) cm += c[i * LANES + l] / N;
            if (!finite_bits(xi2) || !finite_bits(cm)) {
                ++n_bad;
                continue;
            }
            sum_xi2 += xi2;
            sum_log_xi2 += log(xi2 > 0.0 ? xi2 : 1e-300);
            sum_c += cm;
        }
    }
    double elapsed = now_s() - t0, cpu = cpu_s() - c0;
    long good = n_paths - n_bad;
    printf("n_paths=%ld\nn_steps=%ld\ndt=%.17g\nseed=%llu\nprotocol=%d\ngamma=%.17g\n",
           n_paths, n_steps, h, (unsigned long long)seed, protocol, gamma);
    printf("lanes=%d\n", LANES);
    printf("elapsed_s=%.9f\ncpu_s=%.9f\n", elapsed, cpu);
    printf("path_steps_per_s=%.6e\n", (double)n_paths * (double)n_steps / elapsed);
    printf("mean_final_xi2=%.17g\n", good ? sum_xi2 / good : NAN);
    printf("mean_final_log_xi2=%.17g\n", good ? sum_log_xi2 / good : NAN);
    printf("mean_final_c=%.17g\n", good ? sum_c / good : NAN);
    printf("n_nonfinite=%ld\n", n_bad);
    return 0;
}

/* ------------------------------------------------------------------ file mode */

static void read_exact(FILE *f, void *buf, size_t size, size_t count, const char *what) {
    if (fread(buf, size, count, f) != count) {
        fprintf(stderr, "simd_loop: short read of %s\n", what);
        exit(2);
    }
}

static double *read_doubles(FILE *f, size_t count, const char *what) {
    double *a = malloc(sizeof(double) * (count ? count : 1));
    if (!a) exit(2);
    read_exact(f, a, sizeof(double), count, what);
    return a;
}

static int file_mode(const char *in_path, const char *out_path) {
    FILE *f = fopen(in_path, "rb");
    if (!f) {
        perror(in_path);
        return 2;
    }
    int64_t hdr[6];
    double par[5];
    read_exact(f, hdr, sizeof(int64_t), 6, "header");
    read_exact(f, par, sizeof(double), 5, "parameters");
    const int N = (int)hdr[0], n = (int)hdr[1], m = (int)hdr[2];
    const long n_paths = (long)hdr[3], n_steps = (long)hdr[4];
    if (N < 1 || n < 1 || m < 1 || n_paths < 0 || n_steps < 0 ||
        (hdr[5] != PROTOCOL_UNIFIED && hdr[5] != PROTOCOL_UNDIRECTED)) {
        fprintf(stderr, "simd_loop: bad header\n");
        return 2;
    }
    model_t M;
    M.N = N;
    M.n = n;
    M.m = m;
    M.protocol = (int)hdr[5];
    const double h = par[0];
    M.gamma = par[1];
    M.mu = par[2];
    M.k1 = par[3];
    M.k2 = par[4];
    M.A = read_doubles(f, (size_t)(n * n), "A");
    M.B = read_doubles(f, (size_t)(n * m), "B");
    M.C = read_doubles(f, (size_t)(n * n), "C");
    M.P = read_doubles(f, (size_t)(n * n), "P");
    M.K = read_doubles(f, (size_t)(m * n), "K");
    M.G = read_doubles(f, (size_t)(n * n), "Gamma");
    double *W = read_doubles(f, (size_t)N * (size_t)N, "W");
    double *x0 = read_doubles(f, (size_t)(N * n), "x0");
    double *c0 = read_doubles(f, (size_t)N, "c0");
    double *dW = read_doubles(f, (size_t)n_paths * (size_t)n_steps, "dW");
    fclose(f);
    double *L = malloc(sizeof(double) * (size_t)N * (size_t)N);
    laplacian(N, W, L);
    M.L = L;

    work_t w;
    work_alloc(&w, N, n, m);
    double *x = rows((size_t)(N * n)), *c = rows((size_t)N), *dWb = rows((size_t)n_steps);
    double *xs = malloc(sizeof(double) * ((size_t)n_paths * (size_t)(N * n) + 1));
    double *cs = malloc(sizeof(double) * ((size_t)n_paths * (size_t)N + 1));
    double t0 = now_s();
    for (long first = 0; first < n_paths; first += LANES) {
        const int lanes = n_paths - first < LANES ? (int)(n_paths - first) : LANES;
        for (int k = 0; k < N * n; ++k)
            for (int l = 0; l < LANES; ++l) x[k * LANES + l] = x0[k];
        for (int i = 0; i < N; ++i)
            for (int l = 0; l < LANES; ++l) c[i * LANES + l] = c0[i];
        for (long s = 0; s < n_steps; ++s)
            for (int l = 0; l < LANES; ++l)
                dWb[s * LANES + l] = l < lanes ? dW[(first + l) * n_steps + s] : 0.0;
        if (n == 2 && m == 1)
            block_dw(&M, 2, 1, x, c, n_steps, h, dWb, &w);
        else
            block_dw(&M, n, m, x, c, n_steps, h, dWb, &w);
        for (int l = 0; l < lanes; ++l) {
            for (int k = 0; k < N * n; ++k) xs[(first + l) * (N * n) + k] = x[k * LANES + l];
            for (int i = 0; i < N; ++i) cs[(first + l) * N + i] = c[i * LANES + l];
        }
    }
    double elapsed = now_s() - t0;

    FILE *o = fopen(out_path, "wb");
    if (!o) {
        perror(out_path);
        return 2;
    }
    size_t nx = (size_t)n_paths * (size_t)(N * n), nc = (size_t)n_paths * (size_t)N;
    if (fwrite(xs, sizeof(double), nx, o) != nx || fwrite(cs, sizeof(double), nc, o) != nc) {
        fprintf(stderr, "simd_loop: short write\n");
        return 2;
    }
    fclose(o);
    printf("elapsed_s=%.9f\n", elapsed);
    return 0;
}

int main(int argc, char **argv) {
    if (argc >= 6 && argc <= 8 && strcmp(argv[1], "run") == 0) {
        long n_paths = atol(argv[2]), n_steps = atol(argv[3]);
        double h = strtod(argv[4], NULL);
        uint64_t seed = strtoull(argv[5], NULL, 10);
        int protocol = PROTOCOL_UNIFIED;
        if (argc >= 7) {
            if (strcmp(argv[6], "undirected") == 0) {
                protocol = PROTOCOL_UNDIRECTED;
            } else if (strcmp(argv[6], "unified") != 0) {
                fprintf(stderr, "simd_loop run: PROTOCOL must be unified or undirected\n");
                return 2;
            }
        }
        double gamma = argc == 8 ? strtod(argv[7], NULL)
                                 : (protocol == PROTOCOL_UNDIRECTED ? 1.0 : 0.0);
        if (n_paths < 1 || n_steps < 1 || !(h > 0.0)) {
            fprintf(stderr, "simd_loop run: need N_PATHS >= 1, N_STEPS >= 1, DT > 0\n");
            return 2;
        }
        return run_mode(n_paths, n_steps, h, seed, protocol, gamma);
    }
    if (argc == 4 && strcmp(argv[1], "file") == 0) return file_mode(argv[2], argv[3]);
    fprintf(stderr,
            "usage: %s run N_PATHS N_STEPS DT SEED [unified|undirected [GAMMA]]\n"
            "       %s file IN.bin OUT.bin\n",
            argv[0], argv[0]);
    return 2;
}
