// The Mamba mixer's output gate y ⊙ SiLU(z), z the last D channels of xz (B, L, 2D); see
// src/ops/gate.rs for the CPU version and the shapes.
#include "common.cuh"

// out[r, i] = y[r, i] · SiLU(xz[r, D + i]) for n = rows·D elements.
extern "C" __global__ void madiff_gate_fwd(const float* y, const float* xz, float* out,
                                           unsigned int n, unsigned int d) {
    for (unsigned int e = blockIdx.x * blockDim.x + threadIdx.x; e < n; e += gridDim.x * blockDim.x) {
        unsigned int r = e / d, i = e % d;
        out[e] = y[e] * madiff_silu(xz[(size_t)r * 2 * d + d + i]);
    }
}

// gy = g · SiLU(z); gxz[:, D:] = g · y · SiLU'(z); gxz[:, :D] = 0 (the gate does not read x).
extern "C" __global__ void madiff_gate_bwd(const float* y, const float* xz, const float* g,
                                           float* gy, float* gxz, unsigned int n, unsigned int d) {
    for (unsigned int e = blockIdx.x * blockDim.x + threadIdx.x; e < n; e += gridDim.x * blockDim.x) {
        unsigned int r = e / d, i = e % d;
        size_t zi = (size_t)r * 2 * d + d + i;
        float z = xz[zi];
        gy[e] = g[e] * madiff_silu(z);
        gxz[zi] = g[e] * y[e] * madiff_silu_grad(z);
        gxz[zi - d] = 0.0f;
    }
}
