// Runs madiff's CUDA kernels under emu.h with the launch configurations of src/ops/cuda/*.rs.
// Usage: driver OP SIZES… < inputs > outputs, every array raw little-endian f32 in the order
// listed per op below; used by src/ops/cuda/emulated_tests.rs.
#include <math.h>

#include "emu.h"
// clang-format off
#include "../common.cuh"
#include "../gate.cu"
#include "../adamw.cu"
#include "../conv.cu"
#include "../norm.cu"
#include "../scan.cu"
// clang-format on

#include <cstdio>
#include <cstdlib>
#include <string>

static std::vector<float> take(size_t n) {
    std::vector<float> v(n);
    if (n && fread(v.data(), sizeof(float), n, stdin) != n) {
        fprintf(stderr, "driver: short input\n");
        exit(2);
    }
    return v;
}
static void give(const std::vector<float>& v) { fwrite(v.data(), sizeof(float), v.size(), stdout); }

// src/ops/cuda/mod.rs `elementwise`.
static dim3 ew(size_t n) {
    size_t b = (n + 255) / 256;
    b = std::clamp<size_t>(b, 1, 1 << 20);
    return dim3{(unsigned)b, 1, 1};
}
static const dim3 EW_BLOCK{256, 1, 1};
// src/ops/cuda/norm.rs `per_row` / `per_column` (and conv's weight-gradient launch).
static dim3 row_block(int d) { return dim3{(unsigned)std::clamp((d + 31) / 32, 1, 8) * 32, 1, 1}; }
static dim3 col_grid(int d) { return dim3{(unsigned)((d + 31) / 32), 1, 1}; }
static const dim3 COL_BLOCK{32, 16, 1};

int main(int argc, char** argv) {
    if (argc < 2) return 2;
    std::string op = argv[1];
    auto arg = [&](int i) { return atoi(argv[i]); };
    if (op == "gate") {  // n d : y(n) xz(2n) g(n) → out(n) gy(n) gxz(2n)
        unsigned n = arg(2), d = arg(3);
        auto y = take(n), xz = take(2 * n), g = take(n);
        std::vector<float> out(n), gy(n), gxz(2 * n, 7.0f);
        emu_launch(ew(n), EW_BLOCK, [&] { madiff_gate_fwd(y.data(), xz.data(), out.data(), n, d); });
        emu_launch(ew(n), EW_BLOCK, [&] { madiff_gate_bwd(y.data(), xz.data(), g.data(), gy.data(), gxz.data(), n, d); });
        give(out); give(gy); give(gxz);
    } else if (op == "conv") {  // B L D K rev : xz w bias g → y gxz gw gb
        int B = arg(2), L = arg(3), D = arg(4), K = arg(5), rev = arg(6);
        size_t n = (size_t)B * L * D;
        auto xz = take(2 * n), w = take(D * K), bias = take(D), g = take(n);
        std::vector<float> y(n), gpre(n), gxz(2 * n, 7.0f), gw(D * K), gb(D);
        emu_launch(ew(n), EW_BLOCK, [&] { madiff_conv_fwd(xz.data(), w.data(), bias.data(), y.data(), B, L, D, K, rev); });
        emu_launch(ew(n), EW_BLOCK, [&] { madiff_conv_bwd_pre(xz.data(), w.data(), bias.data(), g.data(), gpre.data(), B, L, D, K, rev); });
        emu_launch(ew(n), EW_BLOCK, [&] { madiff_conv_bwd_x(w.data(), gpre.data(), gxz.data(), B, L, D, K, rev); });
        emu_launch(col_grid(D), COL_BLOCK, [&] { madiff_conv_bwd_wb(xz.data(), gpre.data(), gw.data(), gb.data(), B, L, D, K, rev); });
        give(y); give(gxz); give(gw); give(gb);
    } else if (op == "rms") {  // rows D eps*1e9 : x w g → y gx gw
        int rows = arg(2), D = arg(3);
        float eps = atof(argv[4]);
        size_t n = (size_t)rows * D;
        auto x = take(n), w = take(D), g = take(n);
        std::vector<float> y(n), gx(n), rstd(rows), gw(D);
        emu_launch(dim3{(unsigned)rows, 1, 1}, row_block(D), [&] { madiff_rms_fwd(x.data(), w.data(), y.data(), D, eps); });
        emu_launch(dim3{(unsigned)rows, 1, 1}, row_block(D), [&] { madiff_rms_bwd_x(x.data(), w.data(), g.data(), gx.data(), rstd.data(), D, eps); });
        emu_launch(col_grid(D), COL_BLOCK, [&] { madiff_rms_bwd_w(x.data(), g.data(), rstd.data(), gw.data(), rows, D); });
        give(y); give(gx); give(gw);
    } else if (op == "ln") {  // rows D eps : x w b g → y gx gw gb
        int rows = arg(2), D = arg(3);
        float eps = atof(argv[4]);
        size_t n = (size_t)rows * D;
        auto x = take(n), w = take(D), b = take(D), g = take(n);
        std::vector<float> y(n), gx(n), mean(rows), rstd(rows), gw(D), gb(D);
        emu_launch(dim3{(unsigned)rows, 1, 1}, row_block(D), [&] { madiff_ln_fwd(x.data(), w.data(), b.data(), y.data(), D, eps); });
        emu_launch(dim3{(unsigned)rows, 1, 1}, row_block(D), [&] { madiff_ln_bwd_x(x.data(), w.data(), g.data(), gx.data(), mean.data(), rstd.data(), D, eps); });
        emu_launch(col_grid(D), COL_BLOCK, [&] { madiff_ln_bwd_wb(x.data(), g.data(), mean.data(), rstd.data(), gw.data(), gb.data(), rows, D); });
        give(y); give(gx); give(gw); give(gb);
    } else if (op == "scan") {  // B L D N rev NS : x dbc params gy → y gx gdbc gp
        int B = arg(2), L = arg(3), D = arg(4), N = arg(5), rev = arg(6), NS = arg(7);
        size_t W = D + 2 * N;
        auto x = take((size_t)B * L * D), dbc = take((size_t)B * L * W), p = take((size_t)D * (N + 2)),
             gy = take((size_t)B * L * D);
        int nblk = (D + 127) / 128;
        std::vector<float> y((size_t)B * L * D), gx(y.size()), gdbc((size_t)B * L * W),
            part((size_t)B * nblk * L * 2 * N), gpp((size_t)B * D * (N + 2)), gp((size_t)D * (N + 2));
        dim3 grid{(unsigned)nblk, (unsigned)B, 1}, block{128, 1, 1};
#define RUN(W_)                                                                                              \
    if (NS == W_) {                                                                                          \
        emu_launch(grid, block, [&] { madiff_scan_fwd_n##W_(x.data(), dbc.data(), p.data(), y.data(), L, D, N, rev); }); \
        emu_launch(grid, block, [&] {                                                                        \
            madiff_scan_bwd_n##W_(x.data(), dbc.data(), p.data(), gy.data(), gx.data(), gdbc.data(), part.data(), \
                                  gpp.data(), L, D, N, rev);                                                 \
        });                                                                                                  \
    }
        RUN(4) RUN(8) RUN(16) RUN(32) RUN(64)
        emu_launch(ew((size_t)B * L * 2 * N), EW_BLOCK, [&] { madiff_scan_bwd_bc(part.data(), gdbc.data(), B, L, D, N, nblk); });
        emu_launch(ew((size_t)D * (N + 2)), EW_BLOCK, [&] { madiff_scan_bwd_params(gpp.data(), gp.data(), B, D, N); });
        give(y); give(gx); give(gdbc); give(gp);
    } else if (op == "adamw") {  // n : p g m v hyper(9) → p m v
        unsigned n = arg(2);
        auto p = take(n), g = take(n), m = take(n), v = take(n), h = take(9);
        emu_launch(ew(n), EW_BLOCK, [&] {
            madiff_adamw(p.data(), g.data(), m.data(), v.data(), n, h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
        });
        give(p); give(m); give(v);
    } else {
        fprintf(stderr, "driver: unknown op %s\n", op.c_str());
        return 2;
    }
    return 0;
}
