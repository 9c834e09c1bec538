// RMSNorm and LayerNorm over the last dimension, forward and backward; see src/ops/norm.rs.
// Row kernels run one block per row (blockDim.x a multiple of 32); the weight-gradient kernels
// reduce columns with block (32, MADIFF_NORM_ROWS), adding the row partials in a fixed order.
#include "common.cuh"

#define MADIFF_NORM_ROWS 16

// RMSNorm (mambapy): y = x · 1/sqrt(mean(x²) + eps) · w.
extern "C" __global__ void madiff_rms_fwd(const float* x, const float* w, float* y, int D, float eps) {
    __shared__ float smem[32];
    const float* xr = x + (size_t)blockIdx.x * D;
    float* yr = y + (size_t)blockIdx.x * D;
    float ss = 0.0f;
    for (int i = threadIdx.x; i < D; i += blockDim.x) ss += xr[i] * xr[i];
    float r = 1.0f / sqrtf(madiff_block_sum(ss, smem) / D + eps);
    for (int i = threadIdx.x; i < D; i += blockDim.x) yr[i] = xr[i] * r * w[i];
}

// With x̂ = x·r and ĝ = g·w: dx = r·(ĝ − x̂·mean(ĝ·x̂)). Also stores r per row for the weight
// gradient.
extern "C" __global__ void madiff_rms_bwd_x(const float* x, const float* w, const float* g, float* gx,
                                            float* rstd, int D, float eps) {
    __shared__ float smem[32];
    size_t o = (size_t)blockIdx.x * D;
    float ss = 0.0f;
    for (int i = threadIdx.x; i < D; i += blockDim.x) ss += x[o + i] * x[o + i];
    float r = 1.0f / sqrtf(madiff_block_sum(ss, smem) / D + eps);
    float m = 0.0f;
    for (int i = threadIdx.x; i < D; i += blockDim.x) m += g[o + i] * w[i] * x[o + i] * r;
    m = madiff_block_sum(m, smem) / D;
    for (int i = threadIdx.x; i < D; i += blockDim.x) gx[o + i] = r * (g[o + i] * w[i] - x[o + i] * r * m);
    if (threadIdx.x == 0) rstd[blockIdx.x] = r;
}

// gw[i] = Σ_rows g·x·r.
extern "C" __global__ void madiff_rms_bwd_w(const float* x, const float* g, const float* rstd, float* gw,
                                            int rows, int D) {
    __shared__ float part[MADIFF_NORM_ROWS][32];
    int i = blockIdx.x * 32 + threadIdx.x;
    float acc = 0.0f;
    if (i < D)
        for (int r = threadIdx.y; r < rows; r += MADIFF_NORM_ROWS)
            acc += g[(size_t)r * D + i] * x[(size_t)r * D + i] * rstd[r];
    part[threadIdx.y][threadIdx.x] = acc;
    __syncthreads();
    if (threadIdx.y == 0 && i < D) {
        float t = 0.0f;
        for (int q = 0; q < MADIFF_NORM_ROWS; ++q) t += part[q][threadIdx.x];
        gw[i] = t;
    }
}

// Mean and 1/sqrt(biased variance + eps) of row `o`, two passes as the CPU kernel.
__device__ __forceinline__ void madiff_moments(const float* x, size_t o, int D, float eps, float* smem,
                                               float* mu, float* r) {
    float s = 0.0f;
    for (int i = threadIdx.x; i < D; i += blockDim.x) s += x[o + i];
    float m = madiff_block_sum(s, smem) / D;
    float v = 0.0f;
    for (int i = threadIdx.x; i < D; i += blockDim.x) v += (x[o + i] - m) * (x[o + i] - m);
    *mu = m;
    *r = 1.0f / sqrtf(madiff_block_sum(v, smem) / D + eps);
}

// LayerNorm (PyTorch): y = (x − mean)·r·w + b.
extern "C" __global__ void madiff_ln_fwd(const float* x, const float* w, const float* b, float* y, int D,
                                         float eps) {
    __shared__ float smem[32];
    size_t o = (size_t)blockIdx.x * D;
    float mu, r;
    madiff_moments(x, o, D, eps, smem, &mu, &r);
    for (int i = threadIdx.x; i < D; i += blockDim.x) y[o + i] = (x[o + i] - mu) * r * w[i] + b[i];
}

// dx = r·(ĝ − mean(ĝ) − x̂·mean(ĝ·x̂)), ĝ = g·w; stores mean and r per row.
extern "C" __global__ void madiff_ln_bwd_x(const float* x, const float* w, const float* g, float* gx,
                                           float* mean, float* rstd, int D, float eps) {
    __shared__ float smem[32];
    size_t o = (size_t)blockIdx.x * D;
    float mu, r;
    madiff_moments(x, o, D, eps, smem, &mu, &r);
    float m1 = 0.0f, m2 = 0.0f;
    for (int i = threadIdx.x; i < D; i += blockDim.x) {
        float gh = g[o + i] * w[i];
        m1 += gh;
        m2 += gh * (x[o + i] - mu) * r;
    }
    m1 = madiff_block_sum(m1, smem) / D;
    m2 = madiff_block_sum(m2, smem) / D;
    for (int i = threadIdx.x; i < D; i += blockDim.x) {
        float xh = (x[o + i] - mu) * r;
        gx[o + i] = r * (g[o + i] * w[i] - m1 - xh * m2);
    }
    if (threadIdx.x == 0) {
        mean[blockIdx.x] = mu;
        rstd[blockIdx.x] = r;
    }
}

// gw[i] = Σ_rows g·x̂, gb[i] = Σ_rows g.
extern "C" __global__ void madiff_ln_bwd_wb(const float* x, const float* g, const float* mean,
                                            const float* rstd, float* gw, float* gb, int rows, int D) {
    __shared__ float pw[MADIFF_NORM_ROWS][32];
    __shared__ float pb[MADIFF_NORM_ROWS][32];
    int i = blockIdx.x * 32 + threadIdx.x;
    float aw = 0.0f, ab = 0.0f;
    if (i < D)
        for (int r = threadIdx.y; r < rows; r += MADIFF_NORM_ROWS) {
            float gv = g[(size_t)r * D + i];
            aw += gv * (x[(size_t)r * D + i] - mean[r]) * rstd[r];
            ab += gv;
        }
    pw[threadIdx.y][threadIdx.x] = aw;
    pb[threadIdx.y][threadIdx.x] = ab;
    __syncthreads();
    if (threadIdx.y == 0 && i < D) {
        float tw = 0.0f, tb = 0.0f;
        for (int q = 0; q < MADIFF_NORM_ROWS; ++q) {
            tw += pw[q][threadIdx.x];
            tb += pb[q][threadIdx.x];
        }
        gw[i] = tw;
        gb[i] = tb;
    }
}
