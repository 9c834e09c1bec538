// Causal depthwise Conv1d (left padding K − 1) fused with its bias and SiLU; see src/ops/conv.rs.
// xz is (B, L, 2D) and only its first D channels (x) are read; w is the (D, 1, K) Conv1d weight.
// With `rev` the convolution is anti-causal (x[l + (K−1) − j]).
#include "common.cuh"

// Largest d_conv the weight-gradient kernel supports (the host checks).
#define MADIFF_CONV_MAX_K 16
// Rows per column block of the weight-gradient reduction.
#define MADIFF_CONV_ROWS 16

// Source position of tap j for output position l, or −1 outside the sequence.
__device__ __forceinline__ int madiff_conv_src(int l, int j, int L, int K, int rev) {
    int off = K - 1 - j;
    if (rev) return l + off < L ? l + off : -1;
    return l >= off ? l - off : -1;
}

// Pre-activation bias[d] + Σ_j w[d, j]·x[b, src(l, j), d].
__device__ __forceinline__ float madiff_conv_pre(const float* xz, const float* w, const float* bias,
                                                 int b, int l, int d, int L, int D, int K, int rev) {
    float acc = bias[d];
    for (int j = 0; j < K; ++j) {
        int s = madiff_conv_src(l, j, L, K, rev);
        if (s >= 0) acc += w[d * K + j] * xz[((size_t)b * L + s) * 2 * D + d];
    }
    return acc;
}

// y[b, l, d] = SiLU(pre(b, l, d)), one thread per output element.
extern "C" __global__ void madiff_conv_fwd(const float* xz, const float* w, const float* bias,
                                           float* y, int B, int L, int D, int K, int rev) {
    size_t n = (size_t)B * L * D;
    for (size_t e = blockIdx.x * (size_t)blockDim.x + threadIdx.x; e < n; e += (size_t)gridDim.x * blockDim.x) {
        int d = e % D;
        size_t row = e / D;
        int b = row / L, l = row % L;
        y[e] = madiff_silu(madiff_conv_pre(xz, w, bias, b, l, d, L, D, K, rev));
    }
}

// gpre[b, l, d] = g[b, l, d] · SiLU'(pre(b, l, d)): the gradient at the pre-activation.
extern "C" __global__ void madiff_conv_bwd_pre(const float* xz, const float* w, const float* bias,
                                               const float* g, float* gpre, int B, int L, int D, int K,
                                               int rev) {
    size_t n = (size_t)B * L * D;
    for (size_t e = blockIdx.x * (size_t)blockDim.x + threadIdx.x; e < n; e += (size_t)gridDim.x * blockDim.x) {
        int d = e % D;
        size_t row = e / D;
        int b = row / L, l = row % L;
        gpre[e] = g[e] * madiff_silu_grad(madiff_conv_pre(xz, w, bias, b, l, d, L, D, K, rev));
    }
}

// gxz[b, s, d] = Σ over the taps j that read x[b, s, d]: gpre[b, l, d]·w[d, j]; gxz[b, s, D + d] = 0.
extern "C" __global__ void madiff_conv_bwd_x(const float* w, const float* gpre, float* gxz, int B,
                                             int L, int D, int K, int rev) {
    size_t n = (size_t)B * L * D;
    for (size_t e = blockIdx.x * (size_t)blockDim.x + threadIdx.x; e < n; e += (size_t)gridDim.x * blockDim.x) {
        int d = e % D;
        size_t row = e / D;
        int b = row / L, s = row % L;
        float acc = 0.0f;
        for (int j = 0; j < K; ++j) {
            int off = K - 1 - j;
            int l = rev ? s - off : s + off;  // the output position whose tap j reads s
            if (l >= 0 && l < L) acc += gpre[((size_t)b * L + l) * D + d] * w[d * K + j];
        }
        size_t o = row * 2 * D + d;
        gxz[o] = acc;
        gxz[o + D] = 0.0f;
    }
}

// gw[d, j] = Σ_{b,l} gpre[b, l, d]·x[b, src(l, j), d] and gb[d] = Σ_{b,l} gpre[b, l, d].
// Block (32, MADIFF_CONV_ROWS): threadIdx.x walks 32 adjacent channels, threadIdx.y the rows;
// the MADIFF_CONV_ROWS partial sums are added in row order.
extern "C" __global__ void madiff_conv_bwd_wb(const float* xz, const float* gpre, float* gw, float* gb,
                                              int B, int L, int D, int K, int rev) {
    __shared__ float part[MADIFF_CONV_ROWS][32];
    int d = blockIdx.x * 32 + threadIdx.x;
    float acc[MADIFF_CONV_MAX_K + 1];
    for (int j = 0; j <= K; ++j) acc[j] = 0.0f;
    if (d < D) {
        for (int r = threadIdx.y; r < B * L; r += MADIFF_CONV_ROWS) {
            int b = r / L, l = r % L;
            float gp = gpre[(size_t)r * D + d];
            for (int j = 0; j < K; ++j) {
                int s = madiff_conv_src(l, j, L, K, rev);
                if (s >= 0) acc[j] += gp * xz[((size_t)b * L + s) * 2 * D + d];
            }
            acc[K] += gp;
        }
    }
    for (int j = 0; j <= K; ++j) {
        part[threadIdx.y][threadIdx.x] = acc[j];
        __syncthreads();
        if (threadIdx.y == 0 && d < D) {
            float t = 0.0f;
            for (int q = 0; q < MADIFF_CONV_ROWS; ++q) t += part[q][threadIdx.x];
            if (j < K) gw[d * K + j] = t; else gb[d] = t;
        }
        __syncthreads();
    }
}
