// The fused AdamW update (decoupled weight decay, as PyTorch); see src/optim.rs.
// p ← p − lr·decay·p; m ← β1·m + c1·g; v ← β2·v + c2·g²; p ← p − lr·(m/bc1)/(sqrt(v/bc2) + eps),
// with c1 = 1 − β1, c2 = 1 − β2, bc1/bc2 the bias corrections, all formed in f64 on the host.
extern "C" __global__ void madiff_adamw(float* p, const float* g, float* m, float* v, unsigned int n,
                                        float lr, float decay, float b1, float b2, float c1, float c2,
                                        float bc1, float bc2, float eps) {
    for (unsigned int i = blockIdx.x * blockDim.x + threadIdx.x; i < n; i += gridDim.x * blockDim.x) {
        float pi = p[i], gi = g[i];
        pi -= lr * decay * pi;
        float mi = b1 * m[i] + c1 * gi;
        float vi = b2 * v[i] + c2 * gi * gi;
        m[i] = mi;
        v[i] = vi;
        float mh = mi / bc1, vh = vi / bc2;
        p[i] = pi - lr * mh / (sqrtf(vh) + eps);
    }
}
