// Shared device helpers of madiff's fused CUDA kernels (f32 throughout).
//
// The formulas are those of the CPU kernels in src/ops/kernel.rs; the CPU versions use a
// polynomial exp (relative error < 3e-7), these use the CUDA math library's expf/log1pf
// (a few ulp), so the two agree to f32 rounding, well inside the golden tolerances.
#pragma once

// Deterministic reductions: every sum below is formed in a fixed order (warp shuffles with fixed
// offsets, then warps in index order), never with atomics, so a run is bit-reproducible.

__device__ __forceinline__ float madiff_sigmoid(float x) { return 1.0f / (1.0f + expf(-x)); }

// SiLU(x) = x·σ(x).
__device__ __forceinline__ float madiff_silu(float x) { return x * madiff_sigmoid(x); }

// d SiLU / dx = σ(x)·(1 + x·(1 − σ(x))).
__device__ __forceinline__ float madiff_silu_grad(float x) {
    float s = madiff_sigmoid(x);
    return s * (1.0f + x * (1.0f - s));
}

// softplus(v) = max(v, 0) + ln(1 + e^{−|v|}), as the CPU kernel forms it.
__device__ __forceinline__ float madiff_softplus(float v) {
    return fmaxf(v, 0.0f) + log1pf(expf(-fabsf(v)));
}

// Sum over a warp; every lane gets the total.
__device__ __forceinline__ float madiff_warp_sum(float v) {
#pragma unroll
    for (int off = 16; off > 0; off >>= 1) v += __shfl_xor_sync(0xffffffffu, v, off);
    return v;
}

// Sum over a 1-D block of blockDim.x threads (a multiple of 32, at most 1024); every thread gets
// the total. `smem` holds 32 floats. Contains __syncthreads: call it from every thread.
__device__ __forceinline__ float madiff_block_sum(float v, float* smem) {
    const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5, warps = blockDim.x >> 5;
    v = madiff_warp_sum(v);
    __syncthreads();  // smem may still be read by a previous call
    if (lane == 0) smem[warp] = v;
    __syncthreads();
    float t = 0.0f;
    for (int w = 0; w < warps; ++w) t += smem[w];
    return t;
}
