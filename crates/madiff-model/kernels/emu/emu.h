// A host-side emulation of the small part of CUDA C++ that madiff's kernels use, so that the
// kernels' arithmetic can be checked against the CPU ops on a machine without a GPU
// (src/ops/cuda/emulated_tests.rs). Not a CUDA implementation: blocks run one after another,
// the threads of a block run as real threads, __syncthreads is a barrier over the block, and a
// warp shuffle is a store, a barrier, a load and a barrier, so it must be reached by every
// thread of the block together (true of every shuffle in kernels/*.cu).
#pragma once
#include <algorithm>
#include <barrier>
#include <cmath>
#include <cstddef>
#include <functional>
#include <memory>
#include <thread>
#include <vector>

struct dim3 {
    unsigned int x = 1, y = 1, z = 1;
};
inline thread_local dim3 threadIdx, blockIdx;
inline dim3 blockDim, gridDim;
inline std::barrier<>* emu_barrier = nullptr;
inline float emu_shuffle[1024];

#define __global__
#define __device__
#define __forceinline__ inline
#define __launch_bounds__(x)
// One block runs at a time, so one static instance per __shared__ array is the block's.
#define __shared__ static

using std::min;
using std::max;

inline void __syncthreads() { emu_barrier->arrive_and_wait(); }

inline unsigned int emu_tid() { return threadIdx.y * blockDim.x + threadIdx.x; }

inline float __shfl_xor_sync(unsigned int, float v, int off) {
    unsigned int t = emu_tid();
    emu_shuffle[t] = v;
    __syncthreads();
    float r = emu_shuffle[t ^ (unsigned int)off];
    __syncthreads();
    return r;
}

// Runs `kernel` over grid × block like a <<<grid, block>>> launch.
inline void emu_launch(dim3 grid, dim3 block, const std::function<void()>& kernel) {
    gridDim = grid;
    blockDim = block;
    const unsigned int n = block.x * block.y * block.z;
    for (unsigned int by = 0; by < grid.y; ++by)
        for (unsigned int bx = 0; bx < grid.x; ++bx) {
            std::barrier<> bar((std::ptrdiff_t)n);
            emu_barrier = &bar;
            std::vector<std::thread> threads;
            threads.reserve(n);
            for (unsigned int ty = 0; ty < block.y; ++ty)
                for (unsigned int tx = 0; tx < block.x; ++tx)
                    threads.emplace_back([=, &kernel] {
                        threadIdx = dim3{tx, ty, 1};
                        blockIdx = dim3{bx, by, 1};
                        kernel();
                    });
            for (auto& t : threads) t.join();
        }
}
