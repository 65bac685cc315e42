// Shared helpers for the CPU and CUDA kernels.
#pragma once

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <numeric>
#include <vector>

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

// Indices 0..n-1 with the largest size(i) first, ties in index order: a thread pool handed the items of a
// batch in this order is not left with a big one while the others are done.
template <typename Size>
std::vector<int64_t> largest_first(int64_t n, Size size) {
    std::vector<int64_t> order(n);
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int64_t a, int64_t b) { return size(a) > size(b); });
    return order;
}

}  // namespace fire3d
