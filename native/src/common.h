// Shared helpers for the CPU and CUDA kernels.
#pragma once

#include <atomic>
#include <cstdint>

#if defined(__CUDACC__)
#define F3D_HD __host__ __device__ inline
#else
#define F3D_HD inline
#endif

namespace fire3d {

// Progress of a long call, readable from Python on another thread while the call runs (GIL released).
struct Progress {
    std::atomic<int64_t> done{0};
    std::atomic<int64_t> total{0};
    void reset(int64_t n) {
        done.store(0);
        total.store(n);
    }
    void step() { done.fetch_add(1); }
};

}  // namespace fire3d
