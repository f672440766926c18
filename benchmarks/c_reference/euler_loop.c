/*
 * Hand-written C reference for the benchmark suite (benchmarks/, `python -m benchmarks`).
 *
 * Euler–Maruyama for N agents dx_i = (A x_i + B u_i) dt + C x_i dw with ONE scalar Brownian
 * increment per path-step shared by all agents ("common" noise), the "unified" adaptive protocol
 * (or the "undirected" one, Sigma_i = 1)
 *
 *   xi_i    = sum_j W_ij (x_i - x_j) = (L x)_i,       L = diag(W 1) - W  (dense)
 *   sigma_i = xi_i' P xi_i
 *   Sigma_i = k1 (k2 + sigma_i / c_i)^mu              (undirected: Sigma_i = 1)
 *   u_i     = c_i Sigma_i K xi_i,                     K = -B'P
 *   x_i    <- x_i + (A x_i + B u_i) h + C x_i dW
 *   c_i    <- c_i + h e^{gamma t} xi_i' Gamma xi_i,   Gamma = P B B' P
 *
 * One path at a time. Normals: xoshiro256++ seeded per path by splitmix64, Box–Muller (both
 * halves used). Plain C99 + libm, no other library:
 *
 *   cc -O3 -march=native -o euler_loop euler_loop.c -lm
 *
 * Modes
 *   euler_loop run  N_PATHS N_STEPS DT SEED [PROTOCOL GAMMA]
 *                                             built-in paper model (Section 5, 6 agents, fixed
 *                                             x0, c0 = 1, k1 = k2 = 1, mu = 1); PROTOCOL
 *                                             "unified" (default; directed graph, GAMMA default 0)
 *                                             or "undirected" (ring with chord, GAMMA default 1);
 *                                             own normals. Prints key=value lines: elapsed_s,
 *                                             cpu_s, path_steps_per_s and checksums (means over paths of
 *                                             final |xi|^2, log|xi|^2, mean_i c_i).
 *   euler_loop file IN.bin OUT.bin            model, initial state and increments read from IN.bin
 *                                             (layout below); the final (x, c) of every path is
 *                                             written to OUT.bin, for exact comparison with the
 *                                             NumPy and sdeint references on the same increments.
 *   euler_loop rng  N_DRAWS SEED              cost of the normal draws alone (normals/s).
 *
 * IN.bin, native byte order: int64 N, n, m, n_paths, n_steps, protocol (0 unified,
 * 1 undirected); float64 dt, gamma, mu, k1, k2;
 * float64 A[n][n], B[n][m], C[n][n], P[n][n], K[m][n], Gamma[n][n], W[N][N], x0[N][n], c0[N],
 * dW[n_paths][n_steps].  OUT.bin: float64 x[n_paths][N][n] then c[n_paths][N].
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* ------------------------------------------------------------------ random numbers */

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t splitmix64(uint64_t *s) {
    uint64_t z = (*s += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

typedef struct {
    uint64_t s[4];
    double spare;
    int has_spare;
} rng_t;

static inline uint64_t xoshiro256pp(rng_t *r) {
    uint64_t *s = r->s;
    const uint64_t result = rotl(s[0] + s[3], 23) + s[0];
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

/* Stream of path `path` under master seed `seed`: splitmix64 keyed by (seed, path). */
static void rng_seed(rng_t *r, uint64_t seed, uint64_t path) {
    uint64_t sm = seed ^ (0xD1B54A32D192ED03ULL * (path + 1));
    for (int k = 0; k < 4; ++k) r->s[k] = splitmix64(&sm);
    r->has_spare = 0;
    r->spare = 0.0;
}

/* Standard normal by Box–Muller; the second value of each pair is kept for the next call. */
static inline double rng_normal(rng_t *r) {
    if (r->has_spare) {
        r->has_spare = 0;
        return r->spare;
    }
    const double two_pi = 6.283185307179586476925286766559;
    double u1 = ((double)(xoshiro256pp(r) >> 11) + 1.0) * 0x1.0p-53; /* (0, 1] */
    double u2 = (double)(xoshiro256pp(r) >> 11) * 0x1.0p-53;         /* [0, 1) */
    double rad = sqrt(-2.0 * log(u1));
    double ang = two_pi * u2;
    r->spare = rad * sin(ang);
    r->has_spare = 1;
    return rad * cos(ang);
}

/* ------------------------------------------------------------------ model */

enum { PROTOCOL_UNIFIED = 0, PROTOCOL_UNDIRECTED = 1 };

typedef struct {
    int N, n, m, protocol;
    double gamma, mu, k1, k2;
    double *A, *B, *C, *P, *K, *G; /* row-major; G = Gamma */
    double *L;                     /* N x N Laplacian */
} model_t;

typedef struct {
    double *xi, *u, *xn; /* N*n, N*m, N*n */
} work_t;

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* CPU time of this process: unlike wall time, it does not grow while other jobs hold the CPU. */
static double cpu_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void *xmalloc(size_t n) {
    void *p = calloc(n ? n : 1, 1);
    if (!p) {
        fprintf(stderr, "euler_loop: out of memory\n");
        exit(2);
    }
    return p;
}

/* xi = L x (row i of L against the agents' states, j ascending). */
static inline void disagreement(const model_t *M, int n, const double *x, double *xi) {
    const int N = M->N;
    for (int i = 0; i < N; ++i) {
        for (int k = 0; k < n; ++k) {
            double s = 0.0;
            for (int j = 0; j < N; ++j) s += M->L[i * N + j] * x[j * n + k];
            xi[i * n + k] = s;
        }
    }
}

static inline double quad(const double *Q, int n, const double *v) {
    double s = 0.0;
    for (int k = 0; k < n; ++k) {
        double t = 0.0;
        for (int l = 0; l < n; ++l) t += Q[k * n + l] * v[l];
        s += v[k] * t;
    }
    return s;
}

/* One Euler–Maruyama step of the joint state (x, c) in place; n, m are passed so that calls
 * with constants (2, 1) are specialised by the compiler after inlining. */
static inline void em_step(const model_t *M, int n, int m, double *x, double *c, double h,
                           double egt, double dW, work_t *w) {
    const int N = M->N;
    disagreement(M, n, x, w->xi);
    for (int i = 0; i < N; ++i) {
        const double *xi = w->xi + i * n;
        double sigma = quad(M->P, n, xi);
        double q = quad(M->G, n, xi);
        double Sig;
        if (M->protocol == PROTOCOL_UNDIRECTED) {
            Sig = 1.0;
        } else {
            double base = M->k2 + sigma / c[i];
            Sig = (M->mu == 1.0) ? M->k1 * base : M->k1 * pow(base, M->mu);
        }
        double g = c[i] * Sig;
        for (int r = 0; r < m; ++r) {
            double s = 0.0;
            for (int k = 0; k < n; ++k) s += M->K[r * n + k] * xi[k];
            w->u[i * m + r] = g * s;
        }
        c[i] = c[i] + h * egt * q; /* xi already holds the old state: safe to update c now */
    }
    for (int i = 0; i < N; ++i) {
        const double *xa = x + i * n;
        const double *ua = w->u + i * m;
        for (int k = 0; k < n; ++k) {
            double drift = 0.0, diff = 0.0;
            for (int l = 0; l < n; ++l) drift += M->A[k * n + l] * xa[l];
            for (int r = 0; r < m; ++r) drift += M->B[k * m + r] * ua[r];
            for (int l = 0; l < n; ++l) diff += M->C[k * n + l] * xa[l];
            w->xn[i * n + k] = xa[k] + drift * h + diff * dW;
        }
    }
    memcpy(x, w->xn, sizeof(double) * (size_t)(N * n));
}

/* A path with increments drawn here (run mode). */
static void path_rng_21(const model_t *M, double *x, double *c, long n_steps, double h,
                        rng_t *r, work_t *w) {
    const double sqh = sqrt(h);
    for (long s = 0; s < n_steps; ++s) {
        double egt = (M->gamma == 0.0) ? 1.0 : exp(M->gamma * (double)s * h);
        em_step(M, 2, 1, x, c, h, egt, sqh * rng_normal(r), w);
    }
}

/* A path with given increments (file mode); same arithmetic as path_rng_21. */
static void path_dw_21(const model_t *M, double *x, double *c, long n_steps, double h,
                       const double *dW, work_t *w) {
    for (long s = 0; s < n_steps; ++s) {
        double egt = (M->gamma == 0.0) ? 1.0 : exp(M->gamma * (double)s * h);
        em_step(M, 2, 1, x, c, h, egt, dW[s], w);
    }
}

static void path_dw_any(const model_t *M, double *x, double *c, long n_steps, double h,
                        const double *dW, work_t *w) {
    for (long s = 0; s < n_steps; ++s) {
        double egt = (M->gamma == 0.0) ? 1.0 : exp(M->gamma * (double)s * h);
        em_step(M, M->n, M->m, x, c, h, egt, dW[s], w);
    }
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
    w->xi = xmalloc(sizeof(double) * (size_t)(N * n));
    w->u = xmalloc(sizeof(double) * (size_t)(N * m));
    w->xn = xmalloc(sizeof(double) * (size_t)(N * n));
}

/* ------------------------------------------------------------------ run mode */

/* Paper, Section 5; P solves A'P + PA - PBB'P + C'PC + I = 0 (engine.solve_sare, Newton,
 * relative residual 6e-17; the paper's printed P does not solve it). */
static double PAPER_A[4] = {-0.5, 0.1, 0.0, -20.0};
static double PAPER_B[2] = {0.0, 1.0};
static double PAPER_C[4] = {0.0, 0.0, 0.0, 6.5};
static double PAPER_P[4] = {0.999981309787869, 0.004323217798236041, 0.004323217798236041,
                             2.6304865139082616};
/* Directed preset (engine.paper.directed_six): leaders 0->1->2->0, followers 0->3, 3->4, 1->4,
 * 4->5, 2->5 (W[i][j] = 1: agent i receives from agent j). */
static double PAPER_W[36] = {
    0, 0, 1, 0, 0, 0,
    1, 0, 0, 0, 0, 0,
    0, 1, 0, 0, 0, 0,
    1, 0, 0, 0, 0, 0,
    0, 1, 0, 1, 0, 0,
    0, 0, 1, 0, 1, 0,
};
/* Undirected preset (engine.paper.undirected_six): ring 0-1-2-3-4-5-0 and the chord 0-3. */
static double PAPER_W_UNDIRECTED[36] = {
    0, 1, 0, 1, 0, 1,
    1, 0, 1, 0, 0, 0,
    0, 1, 0, 1, 0, 0,
    1, 0, 1, 0, 1, 0,
    0, 0, 0, 1, 0, 1,
    1, 0, 0, 0, 1, 0,
};
/* Fixed initial state (uniform on [-2, 2], rounded); benchmarks/model.py holds the same. */
static double PAPER_X0[12] = {-1.4649, -0.3628, -0.0835, 1.4149, 0.5756, -1.5533,
                              0.1085,  -0.7981, -0.2167, -0.0113, 1.0889, -1.7392};

static int run_mode(long n_paths, long n_steps, double h, uint64_t seed, int protocol,
                    double gamma) {
    const int N = 6, n = 2, m = 1;
    double K[2], G[4], L[36];
    for (int k = 0; k < n; ++k) K[k] = -PAPER_P[1 * n + k]; /* -B'P with B = e_2 */
    for (int k = 0; k < n; ++k)
        for (int l = 0; l < n; ++l) G[k * n + l] = PAPER_P[k * n + 1] * PAPER_P[1 * n + l];
    laplacian(N, protocol == PROTOCOL_UNDIRECTED ? PAPER_W_UNDIRECTED : PAPER_W, L);
    model_t M = {N, n, m, protocol, gamma, 1.0, 1.0, 1.0,
                 PAPER_A, PAPER_B, PAPER_C, PAPER_P, K, G, L};
    work_t w;
    work_alloc(&w, N, n, m);
    double x[12], c[6];
    double sum_xi2 = 0.0, sum_log_xi2 = 0.0, sum_c = 0.0;
    long n_bad = 0;
    rng_t r;

    double t0 = now_s(), c0 = cpu_s();
    for (long p = 0; p < n_paths; ++p) {
        memcpy(x, PAPER_X0, sizeof x);
        for (int i = 0; i < N; ++i) c[i] = 1.0;
        rng_seed(&r, seed, (uint64_t)p);
        path_rng_21(&M, x, c, n_steps, h, &r, &w);
        disagreement(&M, n, x, w.xi);
        double xi2 = 0.0, cm = 0.0;
        for (int k = 0; k < N * n; ++k) xi2 += w.xi[k] * w.xi[k];
        for (int i = 0; i < N; ++i) cm += c[i] / N;
        if (!isfinite(xi2) || !isfinite(cm)) {
            ++n_bad;
            continue;
        }
        sum_xi2 += xi2;
        sum_log_xi2 += log(xi2 > 0.0 ? xi2 : 1e-300);
        sum_c += cm;
    }
    double elapsed = now_s() - t0, cpu = cpu_s() - c0;
    long good = n_paths - n_bad;
    printf("n_paths=%ld\nn_steps=%ld\ndt=%.17g\nseed=%llu\nprotocol=%d\ngamma=%.17g\n",
           n_paths, n_steps, h, (unsigned long long)seed, protocol, gamma);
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
        fprintf(stderr, "euler_loop: short read of %s\n", what);
        exit(2);
    }
}

static double *read_doubles(FILE *f, size_t count, const char *what) {
    double *a = xmalloc(sizeof(double) * count);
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
        fprintf(stderr, "euler_loop: bad header\n");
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
    M.L = xmalloc(sizeof(double) * (size_t)N * (size_t)N);
    laplacian(N, W, M.L);

    work_t w;
    work_alloc(&w, N, n, m);
    double *xs = xmalloc(sizeof(double) * (size_t)n_paths * (size_t)(N * n));
    double *cs = xmalloc(sizeof(double) * (size_t)n_paths * (size_t)N);
    double t0 = now_s();
    for (long p = 0; p < n_paths; ++p) {
        double *x = xs + p * (N * n), *c = cs + p * N;
        memcpy(x, x0, sizeof(double) * (size_t)(N * n));
        memcpy(c, c0, sizeof(double) * (size_t)N);
        const double *dWp = dW + p * n_steps;
        if (n == 2 && m == 1)
            path_dw_21(&M, x, c, n_steps, h, dWp, &w);
        else
            path_dw_any(&M, x, c, n_steps, h, dWp, &w);
    }
    double elapsed = now_s() - t0;

    FILE *o = fopen(out_path, "wb");
    if (!o) {
        perror(out_path);
        return 2;
    }
    size_t nx = (size_t)n_paths * (size_t)(N * n), nc = (size_t)n_paths * (size_t)N;
    if (fwrite(xs, sizeof(double), nx, o) != nx || fwrite(cs, sizeof(double), nc, o) != nc) {
        fprintf(stderr, "euler_loop: short write\n");
        return 2;
    }
    fclose(o);
    printf("elapsed_s=%.9f\n", elapsed);
    printf("path_steps_per_s=%.6e\n",
           elapsed > 0 ? (double)n_paths * (double)n_steps / elapsed : 0.0);
    return 0;
}

/* ------------------------------------------------------------------ rng mode */

static int rng_mode(long n_draws, uint64_t seed) {
    rng_t r;
    rng_seed(&r, seed, 0);
    double s = 0.0, s2 = 0.0;
    double t0 = now_s();
    for (long k = 0; k < n_draws; ++k) {
        double z = rng_normal(&r);
        s += z;
        s2 += z * z;
    }
    double elapsed = now_s() - t0;
    printf("elapsed_s=%.9f\nnormals_per_s=%.6e\nmean=%.6g\nvar=%.6g\n", elapsed,
           (double)n_draws / elapsed, s / n_draws, s2 / n_draws - (s / n_draws) * (s / n_draws));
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
                fprintf(stderr, "euler_loop run: PROTOCOL must be unified or undirected\n");
                return 2;
            }
        }
        double gamma = argc == 8 ? strtod(argv[7], NULL)
                                 : (protocol == PROTOCOL_UNDIRECTED ? 1.0 : 0.0);
        if (n_paths < 1 || n_steps < 1 || !(h > 0.0)) {
            fprintf(stderr, "euler_loop run: need N_PATHS >= 1, N_STEPS >= 1, DT > 0\n");
            return 2;
        }
        return run_mode(n_paths, n_steps, h, seed, protocol, gamma);
    }
    if (argc == 4 && strcmp(argv[1], "file") == 0) return file_mode(argv[2], argv[3]);
    if (argc == 4 && strcmp(argv[1], "rng") == 0)
        return rng_mode(atol(argv[2]), strtoull(argv[3], NULL, 10));
    fprintf(stderr,
            "usage: %s run N_PATHS N_STEPS DT SEED [unified|undirected [GAMMA]]\n"
            "       %s file IN.bin OUT.bin\n"
            "       %s rng N_DRAWS SEED\n",
            argv[0], argv[0], argv[0]);
    return 2;
}
