// The selective scan of Mamba (S6) fused with softplus(Δ); see src/ops/scan.rs for the CPU
// version, the layouts and the equations:
//   Δ_l = softplus(dt_l + dt_bias), h_l = exp(Δ_l·A)⊙h_{l−1} + Δ_l·B_l·x_l, y_l = C_l·h_l + D·x_l,
//   A = −exp(A_log).
// x (B, L, D); dbc (B, L, D + 2N) = [dt | B | C]; params (D, N + 2) = [A_log | D | dt_bias].
// One thread owns one (batch item, channel) and keeps its N states in registers (NS ≥ N is the
// compiled width). The backward pass recomputes the states segment by segment (MADIFF_SCAN_SEG
// steps held at a time), so no B×L×D×N buffer exists on the GPU either.
#include "common.cuh"

#define MADIFF_SCAN_SEG 8
// Threads per block of the scan kernels (channels of one batch item).
#define MADIFF_SCAN_THREADS 128

struct ScanRow {
    float x, delta, dt_pre;
    const float* bl;
    const float* cl;
};

__device__ __forceinline__ ScanRow madiff_scan_row(const float* x, const float* dbc, float bias, int b,
                                                   int l, int L, int D, int N, int d) {
    size_t row = (size_t)b * L + l;
    size_t W = D + 2 * N;
    ScanRow r;
    r.x = x[row * D + d];
    r.dt_pre = dbc[row * W + d] + bias;
    r.delta = madiff_softplus(r.dt_pre);
    r.bl = dbc + row * W + D;
    r.cl = r.bl + N;
    return r;
}

template <int NS>
__device__ __forceinline__ void madiff_scan_fwd_impl(const float* x, const float* dbc, const float* params,
                                                     float* y, int L, int D, int N, int rev) {
    int d = blockIdx.x * blockDim.x + threadIdx.x, b = blockIdx.y;
    if (d >= D) return;
    const float* p = params + (size_t)d * (N + 2);
    float a[NS], h[NS];
#pragma unroll
    for (int k = 0; k < NS; ++k) {
        a[k] = k < N ? -expf(p[k]) : 0.0f;
        h[k] = 0.0f;
    }
    float dskip = p[N], bias = p[N + 1];
    for (int step = 0; step < L; ++step) {
        int l = rev ? L - 1 - step : step;
        ScanRow r = madiff_scan_row(x, dbc, bias, b, l, L, D, N, d);
        float dx = r.delta * r.x;
        float acc = dskip * r.x;  // the skip term D·x
#pragma unroll
        for (int k = 0; k < NS; ++k)
            if (k < N) {
                h[k] = expf(r.delta * a[k]) * h[k] + dx * r.bl[k];
                acc += r.cl[k] * h[k];
            }
        y[((size_t)b * L + l) * D + d] = acc;
    }
}

// Backward. Writes gx (B, L, D), the dt column of gdbc, per-block partial sums of the B and C
// gradients `gbc_part` (B, nblk, L, 2N) and per-batch-item parameter gradients `gp_part`
// (B, D, N + 2); madiff_scan_bwd_bc / madiff_scan_bwd_params sum the partials in a fixed order.
template <int NS>
__device__ __forceinline__ void madiff_scan_bwd_impl(const float* x, const float* dbc, const float* params,
                                                     const float* gy, float* gx, float* gdbc,
                                                     float* gbc_part, float* gp_part, int L, int D, int N,
                                                     int rev) {
    __shared__ float red[MADIFF_SCAN_THREADS / 32][2 * NS];
    const int d = blockIdx.x * blockDim.x + threadIdx.x, b = blockIdx.y, nblk = gridDim.x;
    const bool live = d < D;
    const int dd = live ? d : 0;  // dead lanes compute on channel 0 and contribute zeros
    const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
    const size_t W = D + 2 * N;
    const float* p = params + (size_t)dd * (N + 2);
    float a[NS], h[NS], gh[NS], gal[NS], hstart[NS];
    float hist[MADIFF_SCAN_SEG][NS];
#pragma unroll
    for (int k = 0; k < NS; ++k) {
        a[k] = k < N ? -expf(p[k]) : 0.0f;
        gh[k] = 0.0f;
        gal[k] = 0.0f;
    }
    const float dskip = p[N], bias = p[N + 1];
    float gd = 0.0f, gbias = 0.0f;
    const int nseg = (L + MADIFF_SCAN_SEG - 1) / MADIFF_SCAN_SEG;
    for (int seg = nseg - 1; seg >= 0; --seg) {
        const int s0 = seg * MADIFF_SCAN_SEG, s1 = min(L, s0 + MADIFF_SCAN_SEG);
        // Recompute the states: up to the segment start, then the segment itself.
#pragma unroll
        for (int k = 0; k < NS; ++k) h[k] = 0.0f;
        for (int step = 0; step < s1; ++step) {
            if (step == s0) {
#pragma unroll
                for (int k = 0; k < NS; ++k) hstart[k] = h[k];
            }
            int l = rev ? L - 1 - step : step;
            ScanRow r = madiff_scan_row(x, dbc, bias, b, l, L, D, N, dd);
            float dx = r.delta * r.x;
#pragma unroll
            for (int k = 0; k < NS; ++k)
                if (k < N) h[k] = expf(r.delta * a[k]) * h[k] + dx * r.bl[k];
            if (step >= s0) {
#pragma unroll
                for (int k = 0; k < NS; ++k) hist[step - s0][k] = h[k];
            }
        }
        // The adjoint recurrence over the segment, last step first.
        for (int step = s1 - 1; step >= s0; --step) {
            int l = rev ? L - 1 - step : step;
            size_t row = (size_t)b * L + l;
            ScanRow r = madiff_scan_row(x, dbc, bias, b, l, L, D, N, dd);
            float g = live ? gy[row * D + dd] : 0.0f;
            float gdelta = 0.0f, gxs = 0.0f;
            float tc[NS], tb[NS];
#pragma unroll
            for (int k = 0; k < NS; ++k) {
                tc[k] = 0.0f;
                tb[k] = 0.0f;
                if (k < N) {
                    float hc = hist[step - s0][k];
                    float hp = step > s0 ? hist[step - s0 - 1][k] : hstart[k];
                    gh[k] += g * r.cl[k];
                    tc[k] = g * hc;
                    float ab = expf(r.delta * a[k]);
                    float ga = gh[k] * hp * ab;  // ∂L/∂(ΔA)
                    gdelta += ga * a[k] + gh[k] * r.bl[k] * r.x;
                    gal[k] += ga * r.delta * a[k];  // ∂A/∂A_log = A
                    tb[k] = gh[k] * r.delta * r.x;
                    gxs += gh[k] * r.bl[k];
                    gh[k] *= ab;
                }
                if (!live) {
                    tc[k] = 0.0f;
                    tb[k] = 0.0f;
                }
            }
            float gdt = gdelta * madiff_sigmoid(r.dt_pre);
            if (live) {
                gd += g * r.x;
                gbias += gdt;
                gx[row * D + d] = g * dskip + gxs * r.delta;
                gdbc[row * W + d] = gdt;
            }
            // Σ over this block's channels of the B and C gradient terms, in a fixed order.
#pragma unroll
            for (int k = 0; k < NS; ++k) {
                if (k < N) {
                    float sb = madiff_warp_sum(tb[k]);
                    float sc = madiff_warp_sum(tc[k]);
                    if (lane == 0) {
                        red[warp][k] = sb;
                        red[warp][N + k] = sc;
                    }
                }
            }
            __syncthreads();
            if ((int)threadIdx.x < 2 * N) {
                float t = 0.0f;
                for (int w = 0; w < (int)(blockDim.x >> 5); ++w) t += red[w][threadIdx.x];
                gbc_part[(((size_t)b * nblk + blockIdx.x) * L + l) * 2 * N + threadIdx.x] = t;
            }
            __syncthreads();
        }
    }
    if (live) {
        float* gp = gp_part + ((size_t)b * D + d) * (N + 2);
#pragma unroll
        for (int k = 0; k < NS; ++k)
            if (k < N) gp[k] = gal[k];
        gp[N] = gd;
        gp[N + 1] = gbias;
    }
}

#define MADIFF_SCAN_INSTANCE(NS)                                                                     \
    extern "C" __global__ void madiff_scan_fwd_n##NS(const float* x, const float* dbc,              \
                                                     const float* params, float* y, int L, int D,   \
                                                     int N, int rev) {                              \
        madiff_scan_fwd_impl<NS>(x, dbc, params, y, L, D, N, rev);                                  \
    }                                                                                                \
    extern "C" __global__ void __launch_bounds__(MADIFF_SCAN_THREADS) madiff_scan_bwd_n##NS(       \
        const float* x, const float* dbc, const float* params, const float* gy, float* gx,         \
        float* gdbc, float* gbc_part, float* gp_part, int L, int D, int N, int rev) {              \
        madiff_scan_bwd_impl<NS>(x, dbc, params, gy, gx, gdbc, gbc_part, gp_part, L, D, N, rev);    \
    }

MADIFF_SCAN_INSTANCE(4)
MADIFF_SCAN_INSTANCE(8)
MADIFF_SCAN_INSTANCE(16)
MADIFF_SCAN_INSTANCE(32)
MADIFF_SCAN_INSTANCE(64)

// gdbc[b, l, D + t] = Σ_blk gbc_part[b, blk, l, t] for t < 2N (the B then C gradients).
extern "C" __global__ void madiff_scan_bwd_bc(const float* gbc_part, float* gdbc, int B, int L, int D,
                                              int N, int nblk) {
    size_t n = (size_t)B * L * 2 * N;
    for (size_t e = blockIdx.x * (size_t)blockDim.x + threadIdx.x; e < n; e += (size_t)gridDim.x * blockDim.x) {
        int t = e % (2 * N);
        size_t bl = e / (2 * N);
        int b = bl / L, l = bl % L;
        float s = 0.0f;
        for (int k = 0; k < nblk; ++k) s += gbc_part[(((size_t)b * nblk + k) * L + l) * 2 * N + t];
        gdbc[bl * (D + 2 * N) + D + t] = s;
    }
}

// gp[d, j] = Σ_b gp_part[b, d, j]: the A_log, D and dt_bias gradients.
extern "C" __global__ void madiff_scan_bwd_params(const float* gp_part, float* gp, int B, int D, int N) {
    size_t n = (size_t)D * (N + 2);
    for (size_t e = blockIdx.x * (size_t)blockDim.x + threadIdx.x; e < n; e += (size_t)gridDim.x * blockDim.x) {
        float s = 0.0f;
        for (int b = 0; b < B; ++b) s += gp_part[(size_t)b * n + e];
        gp[e] = s;
    }
}
