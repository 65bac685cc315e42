// Error checking for the CUDA kernels.
#pragma once

#include <cuda_runtime.h>

#include <stdexcept>
#include <string>

namespace fire3d {

inline void cuda_check(cudaError_t err, const char* what) {
    if (err != cudaSuccess) throw std::runtime_error(std::string("CUDA error in ") + what + ": " + cudaGetErrorString(err));
}

#define F3D_CUDA(call) ::fire3d::cuda_check((call), #call)
#define F3D_LAUNCH_CHECK() ::fire3d::cuda_check(cudaGetLastError(), "kernel launch")

constexpr int kThreads = 256;
inline unsigned blocks_for(int64_t n) { return (unsigned)((n + kThreads - 1) / kThreads); }

}  // namespace fire3d
